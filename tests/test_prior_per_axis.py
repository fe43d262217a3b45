"""The per-axis encoder and the learned prior theta0 (metacal.symbolic.representation):
torch and CasADi agree, axis structure, ridge toward the prior in all three base learners
(torch, numpy, CasADi), the online laws start at the prior, and artifacts round-trip."""

import dataclasses
import json

import casadi as ca
import numpy as np
import pytest
import torch

from metacal import MetacalError
from metacal.cli import main as cli_main
from metacal.symbolic import representation as rep
from metacal.symbolic.estimators import Estimator
from metacal.symbolic.gains import DEFAULT_GAINS, AdaptiveGains, LSGains
from metacal.symbolic.measurement import Measurement
from metacal.symbolic.observers import ridge_window
from metacal.symbolic.params import QuadParams
from metacal.training import dataset as ds
from metacal.training.meta import MLP, ridge_theta

torch.set_num_threads(1)
SIGNALS, M = ("v", "thrust_acc"), 2           # n_z = 6 (M + 1) = 18, per axis 2 (M + 1) = 6


def _per_axis_net(prior=True, seed=0):
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    axes = rep.axis_indices(SIGNALS, M)
    n_z = rep.signal_dim(SIGNALS) * (M + 1)
    net = MLP([len(axes[0]), 8, 2], rng.normal(size=n_z), rng.uniform(0.5, 2, n_z), "tanh",
              constant_feature=True, axes=axes, prior=prior)
    if prior:
        with torch.no_grad():
            net.theta0.copy_(torch.from_numpy(rng.normal(size=(7, 3))))
    return net, axes


def test_axis_indices_pick_each_axis_of_every_signal_newest_last():
    axes = rep.axis_indices(SIGNALS, M)
    # sample j of the window is z[6 j: 6 j + 6] = [v_x, v_y, v_z, ta_x, ta_y, ta_z]
    assert axes[0] == [0, 3, 6, 9, 12, 15] and axes[2] == [2, 5, 8, 11, 14, 17]
    with pytest.raises(MetacalError, match="per-axis"):
        rep.axis_indices(("v", "q"), M)


def test_per_axis_encoder_torch_equals_casadi_and_permutes_with_the_axes():
    net, axes = _per_axis_net()
    w = net.weights()
    fn = rep.build_phi(w, constant_feature=True, axes=axes)
    z = np.random.default_rng(1).normal(scale=2, size=(200, 18))
    with torch.no_grad():
        ref = net(torch.from_numpy(z)).numpy()
    out = np.asarray(fn.map(200)(z.T)).T
    np.testing.assert_allclose(out, ref, atol=1e-12, rtol=0)
    assert out.shape == (200, 7) and np.all(out[:, 6] == 1)
    # the same network serves each axis: swapping x and y in the input (and in the
    # normalization) swaps the x and y feature blocks
    perm = np.arange(18).reshape(3, 2, 3)[:, :, [1, 0, 2]].reshape(-1)
    w2 = {**w, "x_mean": w["x_mean"][perm], "x_std": w["x_std"][perm]}
    fn2 = rep.build_phi(w2, constant_feature=True, axes=axes)
    out2 = np.asarray(fn2.map(200)(z[:, perm].T)).T
    np.testing.assert_allclose(out2[:, 0:2], out[:, 2:4], atol=1e-12)
    np.testing.assert_allclose(out2[:, 2:4], out[:, 0:2], atol=1e-12)
    np.testing.assert_allclose(out2[:, 4:6], out[:, 4:6], atol=1e-12)


def test_ridge_toward_the_prior_is_the_same_in_torch_numpy_and_casadi():
    rng = np.random.default_rng(2)
    N, k, lam = 10, 4, 0.7
    phi, y = rng.uniform(-1, 1, (1, N, k)), rng.normal(size=(1, N, 3))
    Theta0 = rng.normal(size=(k, 3))
    theta0 = Theta0.T.reshape(-1)                          # axis-major (3k,)
    # the normal equations of argmin ||phi Theta - y||^2 + lam ||Theta - Theta0||^2
    A = phi[0].T @ phi[0] + lam * np.eye(k)
    naive = np.linalg.solve(A, phi[0].T @ y[0] + lam * Theta0)
    np.testing.assert_allclose(ds.ridge_theta(phi, y, lam, theta0)[0], naive, atol=1e-12)
    t = ridge_theta(torch.from_numpy(phi), torch.from_numpy(y), lam,
                    torch.from_numpy(Theta0)).numpy()[0]
    np.testing.assert_allclose(t, naive, atol=1e-12)
    c = np.array(ridge_window(ca.DM(phi[0]), ca.DM(y[0]), lam, theta0))
    np.testing.assert_allclose(c, naive, atol=1e-12)
    # with a huge lambda the data no longer matter: theta -> theta0
    np.testing.assert_allclose(ds.ridge_theta(phi, y, 1e9, theta0)[0], Theta0, atol=1e-7)


def _save(tmp_path, net, axes, name="m"):
    w = net.weights()
    meta = {"kind": "phi", "signals": list(SIGNALS), "history": M, "k": 7,
            "architecture": {"layers": net.sizes, "activation": "tanh",
                             "output_activation": "tanh", "constant_feature": True,
                             "per_axis": True}}
    rep.save_artifact(tmp_path / name, w, meta)
    return tmp_path / name


def test_artifact_round_trip_and_bad_prior_rejected(tmp_path):
    net, axes = _per_axis_net()
    d = _save(tmp_path, net, axes)
    r = rep.load_representation(d)
    assert r.per_axis and r.k == 7 and r.n_theta == 21
    np.testing.assert_array_equal(r.prior, net.theta0.detach().numpy().T.reshape(-1))
    z = np.random.default_rng(3).normal(size=(5, 18))
    with torch.no_grad():
        np.testing.assert_allclose(r.features(z), net(torch.from_numpy(z)).numpy(), atol=1e-12)
    # an artifact without theta0 has a zero prior
    plain, _ = _per_axis_net(prior=False)
    assert not np.any(rep.load_representation(_save(tmp_path, plain, axes, "p")).prior)
    w = net.weights()
    w["theta0"] = w["theta0"][:-1]
    meta = json.loads((d / "meta.json").read_text())
    for key in ("format", "version", "metacal_version", "weights_sha256"):
        meta.pop(key)
    rep.save_artifact(tmp_path / "bad", w, meta)
    with pytest.raises(MetacalError, match="theta0 must be 21 finite numbers"):
        rep.load_representation(tmp_path / "bad")


@pytest.mark.parametrize("name", ["meta-adapt", "meta-ls-fc"])
def test_online_laws_start_at_and_keep_to_the_prior(name, tmp_path):
    """Without information from the data (P ~ 0; RLS lambda huge) theta starts at theta0 and
    stays there; the leakage pulls toward theta0 (theta decays toward 0 when it pulls toward 0,
    or when the laws start at 0)."""
    net, _ = _per_axis_net()
    r = rep.load_representation(_save(tmp_path, net, rep.axis_indices(SIGNALS, M)))
    params, dt = QuadParams(), 0.02
    gains = DEFAULT_GAINS.replace(adaptive=AdaptiveGains(P=1e-12, leakage=5.0, n_c=5),
                                  ls=LSGains(lam=1e12))
    est = Estimator(name, params, gains, "velocity", representation=r)
    est.reset(1)
    rng = np.random.default_rng(5)
    u = np.full((1, 4), params.mass * 9.81 / 4)
    for k in range(60):
        est.step(Measurement(k * dt, np.zeros((1, 3)), rng.normal(size=(1, 3)),
                             np.array([[1.0, 0, 0, 0]]), np.zeros((1, 3)), np.zeros((1, 3))), u)
    np.testing.assert_allclose(est.state[0, est.spec.state_slices["theta"]], r.prior, atol=1e-8)


def test_train_cli_refuses_per_axis_with_a_non_axis_signal(tmp_path, capsys):
    code = cli_main(["train", "--data", str(tmp_path / "none.npz"), "--signals", "v,q",
                     "--per-axis", "--k", "7", "--constant-feature", "--out", str(tmp_path / "m")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "per-axis" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "m").exists()


def test_verify_feature_bounds_cover_the_whole_per_axis_basis(tmp_path):
    """metacal verify --model: one bound per feature of the basis (three per-axis blocks and
    the constant), each holding on random windows; the Lipschitz bound holds too."""
    from metacal.symbolic.network_bounds import model_bounds

    net, axes = _per_axis_net()
    d = _save(tmp_path, net, axes)
    r = rep.load_representation(d)
    nb = model_bounds(d, signal_rate=1.0)
    assert nb.phi_bar.shape == (r.k,) and nb.phi_bar[-1] == 1.0
    rng = np.random.default_rng(6)
    z = rng.normal(scale=3, size=(2000, r.n_z))
    f = r.features(z)
    assert np.all(np.abs(f) <= nb.phi_bar + 1e-12)
    z2 = z + rng.normal(scale=1e-3, size=z.shape)
    ratio = np.linalg.norm(r.features(z2) - f, axis=1) / np.linalg.norm(z2 - z, axis=1)
    assert np.max(ratio) <= nb.lipschitz


def test_verify_bounds_a_linear_block_inside_the_envelope_only(tmp_path, capsys):
    """A basis with a linear block: without --envelope verify refuses it in one line; with
    an envelope of S standard deviations every feature's bound holds on windows inside it
    (and is reached near its corners), and so does the Lipschitz bound."""
    from metacal.cli import main
    from metacal.symbolic.network_bounds import model_bounds

    torch.manual_seed(1)
    rng = np.random.default_rng(1)
    axes = rep.axis_indices(SIGNALS, M)
    n_z = rep.signal_dim(SIGNALS) * (M + 1)
    x_mean, x_std = rng.normal(size=n_z), rng.uniform(0.5, 2, n_z)
    net = MLP([len(axes[0]), 8, 1], x_mean, x_std, "tanh", constant_feature=True, axes=axes,
              prior=True, linear=1)
    meta = {"kind": "phi", "signals": list(SIGNALS), "history": M, "k": 7,
            "architecture": {"layers": net.sizes, "activation": "tanh",
                             "output_activation": "tanh", "constant_feature": True,
                             "per_axis": True, "linear": 1}}
    rep.save_artifact(tmp_path / "lin", net.weights(), meta)
    d = tmp_path / "lin"
    assert main(["verify", "--model", str(d)]) == 2
    assert "pass --envelope S" in capsys.readouterr().err
    S = 3.0
    nb = model_bounds(d, signal_rate=1.0, envelope=S)
    r = rep.load_representation(d)
    assert nb.phi_bar.shape == (r.k,)
    h = rng.uniform(-S, S, size=(3000, n_z))
    h[:1000] = S * np.sign(h[:1000])                         # corners of the envelope
    z = x_mean + x_std * h
    f = r.features(z)
    assert np.all(np.abs(f) <= nb.phi_bar + 1e-9)
    assert np.max(np.abs(f[:, 3:6]) / nb.phi_bar[3:6]) > 0.5  # the linear bound is not loose
    z2 = z + rng.normal(scale=1e-3, size=z.shape)
    ratio = np.linalg.norm(r.features(z2) - f, axis=1) / np.linalg.norm(z2 - z, axis=1)
    assert np.max(ratio) <= nb.lipschitz
    assert main(["verify", "--model", str(d), "--envelope", "3", "--json"]) in (0, 1)
    assert json.loads(capsys.readouterr().out)["assumptions"]["envelope_std"] == 3.0


@pytest.mark.parametrize("trained_on", ["velocity", "imu", None])
def test_meta_laws_fit_the_label_their_representation_was_trained_with(trained_on, tmp_path):
    """On the velocity track the meta-* laws fit theta to the raw velocity difference when the
    representation was trained on velocity-track data (its support labels were raw velocity
    differences: metacal.training.logs, sim.datagen), and to its 20 rad/s low-pass when it was
    trained on the IMU track or does not say. A basis of the constant alone (the network's
    outputs zeroed): meta-ls-window's estimate is then the ridge mean of the last n_c labels
    (meta-adapt and meta-ls-fc take the same label, symbolic/observers.py)."""
    from metacal.symbolic import builder, dmeas

    net, axes = _per_axis_net()
    with torch.no_grad():
        net.layers[-1].weight.zero_()
        net.layers[-1].bias.zero_()
    d = _save(tmp_path, net, axes)
    if trained_on is not None:
        meta = json.loads((d / "meta.json").read_text())
        meta["support_labels"] = {"track": trained_on}
        rep.save_artifact(d, net.weights(), {k: v for k, v in meta.items()
                                             if k not in ("weights_sha256", "format",
                                                          "version", "metacal_version")})
    r = rep.load_representation(d)
    assert r.raw_velocity_labels == (trained_on == "velocity")
    params, dt, n_c, lam = QuadParams(), 0.02, 4, 0.5
    gains = DEFAULT_GAINS.replace(dt=dt, adaptive=AdaptiveGains(P=0.1, n_c=n_c),
                                  ls=LSGains(lam=lam))
    gains = gains.replace(observer=dataclasses.replace(gains.observer, L=[1e-9] * 3))
    est = Estimator("meta-ls-window", params, gains, "velocity", representation=r)
    est.reset(1)
    rng = np.random.default_rng(7)
    u = np.full((1, 4), params.hover_thrust)
    q = np.array([[1.0, 0, 0, 0]])
    v = np.cumsum(rng.normal(scale=0.05, size=(40, 3)), axis=0)
    labels, out = [], []
    alpha = 1 - np.exp(-builder.VELOCITY_DMEAS_CUTOFF * dt)
    filt = np.zeros(3)
    for k in range(40):
        out.append(est.step(Measurement(k * dt, np.zeros((1, 3)), v[k:k + 1], q,
                                        np.zeros((1, 3)), np.zeros((1, 3))), u)[0])
        if k:
            raw = np.asarray(dmeas.from_velocity(v[k - 1], v[k], q[0], u[0].sum(), params,
                                                 dt)).ravel()
            filt = filt + alpha * (raw - filt)
            labels.append(raw if trained_on == "velocity" else filt.copy())
    labels, out = np.array(labels), np.array(out)
    theta0_c = r.prior.reshape(3, r.k)[:, -1]
    expect = (labels[-n_c:].sum(0) + lam * theta0_c) / (n_c + lam)
    np.testing.assert_allclose(out[-1], expect, rtol=1e-6, atol=1e-9)
