import json
import shutil

import casadi as ca
import numpy as np
import pytest
import torch

from metacal import MetacalError
from metacal.cli import main as cli_main
from metacal.formats.dataset import save_dataset
from metacal.sim import datagen
from metacal.sim.datagen import preset_config
from metacal.symbolic import representation as rep
from metacal.symbolic import window
from metacal.training import dataset as ds
from metacal.training.meta import MLP, ridge_theta
from metacal.training.train import TrainConfig, train

torch.set_num_threads(1)


def naive_theta(phi_s, y_s, lam):
    """Full block-diagonal regression: Phi (3N x 3k), Delta (3N,)."""
    N, k = phi_s.shape
    Phi = np.vstack([rep.blockdiag_phi(p) for p in phi_s])
    Delta = y_s.reshape(-1)
    return np.linalg.solve(Phi.T @ Phi + lam * np.eye(3 * k), Phi.T @ Delta)


def test_batched_base_learner_equals_naive_block_diagonal_solve():
    rng = np.random.default_rng(0)
    S, N, k, lam = 40, 10, 4, 0.01
    phi = rng.uniform(-1, 1, (S, N, k))
    y = rng.normal(size=(S, N, 3))
    naive = np.stack([naive_theta(phi[s], y[s], lam) for s in range(S)])
    np.testing.assert_allclose(rep.theta_vector(ds.ridge_theta(phi, y, lam)), naive, atol=1e-10)
    Theta_t = ridge_theta(torch.from_numpy(phi), torch.from_numpy(y), lam).numpy()
    np.testing.assert_allclose(rep.theta_vector(Theta_t), naive, atol=1e-10)
    # and the prediction Phi(z) theta uses the same axis-major order
    d = np.einsum("sik,sk->si", rep.blockdiag_phi(phi[:, -1]), naive)
    np.testing.assert_allclose(d, (phi[:, -1:] @ Theta_t)[:, 0], atol=1e-10)


def _net(n_z=12, k=3, hidden=(16, 8), seed=0):
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    return MLP([n_z, *hidden, k], rng.normal(size=n_z), rng.uniform(0.5, 2, n_z), "tanh")


def test_exported_phi_equals_torch_values_and_jacobians():
    net = _net()
    fn = rep.build_phi(net.weights())
    assert fn.name() == "phi" and fn.name_in() == ["z"] and fn.name_out() == ["phi"]
    z = np.random.default_rng(1).normal(scale=2, size=(1000, 12))
    with torch.no_grad():
        ref = net(torch.from_numpy(z)).numpy()
    np.testing.assert_allclose(np.asarray(fn.map(1000)(z.T)).T, ref, atol=1e-10, rtol=0)
    zs = ca.MX.sym("z", 12)
    jac = ca.Function("phi_jac", [zs], [ca.jacobian(fn(zs), zs)]).map(1000)
    J_ca = np.asarray(jac(z.T)).reshape(3, 1000, 12).transpose(1, 0, 2)  # [J_1, J_2, ...]
    J_t = torch.vmap(torch.func.jacrev(net))(torch.from_numpy(z)).detach().numpy()
    np.testing.assert_allclose(J_ca, J_t, atol=1e-10, rtol=0)


def test_exported_drag_model_equals_torch():
    torch.manual_seed(3)
    net = MLP([13, 16, 3], np.zeros(13), np.ones(13), "linear")
    fn = rep.build_drag_model(net.weights())
    x = np.random.default_rng(2).normal(size=(1000, 13))
    with torch.no_grad():
        ref = net(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(np.asarray(fn.map(1000)(x.T)).T, ref, atol=1e-10, rtol=0)


def test_segment_windows_follow_the_ring_buffer_convention():
    rng = np.random.default_rng(0)
    s = rng.normal(size=(2, 30, 3))
    M = 3
    Z = ds.windows(s, M)
    buf = window.fill(s[:, 0], M + 1)
    for k in range(30):
        buf = window.push(buf, s[:, k]) if k > 0 else buf
        if k >= M:
            np.testing.assert_array_equal(Z[:, k], buf)
            np.testing.assert_array_equal(window.newest(Z[:, k], 3), s[:, k])
    spec = ds.SegmentSpec(M, 5, 2)
    starts = ds.segment_starts(np.array([30, 12]), spec)
    lengths = np.array([30, 12])
    # every segment lies inside its own rollout: first step k0 >= M, last k0 + N + H - 1 < L
    assert np.all(starts[:, 1] >= M)
    assert np.all(starts[:, 1] + spec.steps <= lengths[starts[:, 0]])
    expected = [(0, k) for k in range(M, 30 - spec.steps + 1)] + [
        (1, k) for k in range(M, 12 - spec.steps + 1)]
    assert [tuple(r) for r in starts] == expected
    d_meas, d_true = rng.normal(size=(2, 30, 3)), rng.normal(size=(2, 30, 3))
    z, y_s, y_q = ds.gather(Z, d_meas, d_true, starts, spec)
    b, k0 = starts[7]
    np.testing.assert_array_equal(y_s[7], d_meas[b, k0:k0 + 5])        # support: measured
    np.testing.assert_array_equal(y_q[7], d_true[b, k0 + 4:k0 + 7])    # query: true, kN..kN+H
    np.testing.assert_array_equal(z[7, -1], Z[b, k0 + 6])


def test_representation_api():
    net = _net(n_z=3 * 4, k=3)
    r = rep.Representation(rep.build_phi(net.weights()), 3, ("v",), 3, 3)
    assert (r.n_theta, r.n_z, r.window_length) == (9, 12, 4)
    meas = {"v": np.ones((5, 3)), "p": np.zeros((5, 3))}
    assert r.sample(meas).shape == (5, 3)
    z = np.random.default_rng(0).normal(size=(5, 12))
    P = r.Phi(z)
    assert P.shape == (5, 3, 9)
    phi = r.features(z)
    np.testing.assert_array_equal(P[:, 1, 3:6], phi)
    np.testing.assert_array_equal(P[:, 0, 3:], 0)
    theta = np.arange(9.0)
    np.testing.assert_allclose(r.predict(z, theta), P @ theta, atol=1e-12)
    zs = ca.SX.sym("z", 12)
    assert r.Phi(zs).shape == (3, 9)
    with pytest.raises(MetacalError, match="needs signal"):
        r.sample({"p": np.zeros(3)})


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny")
    for name, preset, seed in (("train", "meta-learn", 0), ("test", "shifted", 1)):
        cfg = preset_config(preset, rollouts=12, seed=seed, duration=(2.0, 3.0))
        save_dataset(root / f"{name}.npz", datagen.generate(cfg))
    return root


CFG = dict(history=2, support=6, epochs=2, hidden=(8,), batch_size=128, stride=3)


@pytest.mark.slow
def test_end_to_end_generate_train_export_load_evaluate(tiny, tmp_path):
    out = tmp_path / "model"
    res = train(TrainConfig(**CFG), tiny / "train.npz", out=out, progress=False)
    assert {p.name for p in out.iterdir()} == {"weights.npz", "meta.json", "checkpoint.pt"}
    model = rep.load_representation(out)
    assert model.history == 2 and model.signals == ("v",) and model.k == 3
    meta = json.loads((out / "meta.json").read_text())
    assert meta["data"]["train"]["sha256"] == rep.file_sha256(tiny / "train.npz")
    assert meta["export_check"]["max_abs_diff"] < 1e-10
    net = res["net"]
    z = np.random.default_rng(0).normal(size=(50, model.n_z))
    with torch.no_grad():
        np.testing.assert_allclose(model.features(z), net(torch.from_numpy(z)).numpy(),
                                   atol=1e-10)
    eval_out = tmp_path / "eval"
    assert cli_main(["evaluate", "--model", str(out), "--data", str(tiny / "test.npz"),
                     "--out", str(eval_out)]) == 0
    r = json.loads((eval_out / "results.json").read_text())
    assert {"model_mse", "hold_mse", "mean_n_mse"} <= set(r)
    assert np.isfinite(r["model_mse"]) and r["support"] == 6


@pytest.mark.slow
def test_resume_continues_exactly(tiny, tmp_path):
    cfg = dict(CFG, patience=99)
    a = train(TrainConfig(**{**cfg, "epochs": 3}), tiny / "train.npz", out=tmp_path / "a",
              progress=False)
    b_dir = tmp_path / "b"
    train(TrainConfig(**{**cfg, "epochs": 2}), tiny / "train.npz", out=b_dir, progress=False)
    assert torch.load(b_dir / "checkpoint.pt", weights_only=True)["state"]["epoch"] == 2
    b = train(TrainConfig(**{**cfg, "epochs": 3}), tiny / "train.npz", out=b_dir, resume=True,
              progress=False, log=lambda *a: None)
    assert b["meta"]["training"]["epochs_run"] == 3
    for key, val in a["net"].weights().items():
        np.testing.assert_array_equal(b["net"].weights()[key], val)
    with pytest.raises(MetacalError, match="different training config"):
        train(TrainConfig(**{**cfg, "epochs": 3, "k": 4}), tiny / "train.npz", out=b_dir,
              resume=True, progress=False)


@pytest.mark.slow
def test_cli_train_and_drag(tiny, tmp_path):
    out = tmp_path / "m"
    assert cli_main(["train", "--data", str(tiny / "train.npz"), "--history", "1",
                     "--support", "5", "--epochs", "1", "--hidden", "8", "--no-progress",
                     "--out", str(out)]) == 0
    assert rep.load_representation(out).history == 1
    assert cli_main(["train", "--data", str(tiny / "train.npz"), "--drag", "--epochs", "1",
                     "--hidden", "8", "--no-progress", "--out", str(tmp_path / "d")]) == 0
    f = rep.load_drag_model(tmp_path / "d")
    assert f.name() == "drag_model" and f.nnz_in(0) == 13 and f.nnz_out(0) == 3
    assert cli_main(["train", "--data", str(tiny / "nope.npz"), "--out", str(out)]) == 2


def _artifact(tmp_path):
    net = _net(n_z=9, k=3, hidden=(8,))
    meta = {"kind": "phi", "signals": ["v"], "signal_dim": 3, "history": 2, "k": 3,
            "architecture": {"layers": [9, 8, 3], "activation": "tanh",
                             "output_activation": "tanh"}}
    out = tmp_path / "art"
    rep.save_artifact(out, net.weights(), meta)
    return out, net


def _one_line_error(path, match):
    with pytest.raises(MetacalError, match=match) as info:
        rep.load_representation(path)
    assert len(str(info.value).splitlines()) == 1


def test_corrupt_or_mismatched_artifacts_rejected(tmp_path):
    out, net = _artifact(tmp_path)
    assert rep.load_representation(out).n_z == 9
    meta = json.loads((out / "meta.json").read_text())

    def variant(name, edit):
        d = tmp_path / name
        shutil.copytree(out, d)
        edit(d)
        return d

    _one_line_error(variant("v", lambda d: (d / "meta.json").write_text(
        json.dumps({**meta, "version": 7}))), "version")
    _one_line_error(variant("h", lambda d: (d / "meta.json").write_text(
        json.dumps({**meta, "history": 3}))), "do not match")
    _one_line_error(variant("kind", lambda d: (d / "meta.json").write_text(
        json.dumps({**meta, "kind": "drag_model"}))), "kind")
    _one_line_error(variant("j", lambda d: (d / "meta.json").write_text("{")), "JSON")
    _one_line_error(variant("w", lambda d: (d / "weights.npz").write_bytes(b"xx")),
                    "does not match")
    _one_line_error(variant("now", lambda d: (d / "weights.npz").unlink()), "no weights.npz")
    # a .casadi file in the directory is never read: garbage there changes nothing
    garbage = variant("garbage", lambda d: (d / "phi.casadi").write_bytes(b"\x00nope" * 9))
    z = np.random.default_rng(0).normal(size=(4, 9))
    np.testing.assert_array_equal(rep.load_representation(garbage).features(z),
                                  rep.load_representation(out).features(z))
    _one_line_error(tmp_path / "missing", "not found")
    with pytest.raises(MetacalError, match="kind"):
        rep.load_drag_model(out)


def test_theta_vector_is_the_inverse_of_the_layout_reader():
    rng = np.random.default_rng(1)
    Theta = rng.normal(size=(5, 4, 3))
    v = rep.theta_vector(Theta)
    assert v.shape == (5, 12)
    for s in range(5):
        np.testing.assert_array_equal(rep.theta_matrix(v[s], 4), Theta[s])
        np.testing.assert_array_equal(v[s, 4:8], Theta[s, :, 1])   # axis-major: theta_y


@pytest.mark.parametrize("flag", [["--physics", "drag"], ["--linear", "1"], ["--k", "4"],
                                  ["--prior"], ["--lam", "0.1"]])
def test_drag_model_refuses_representation_options(tmp_path, capsys, flag):
    """``--drag`` trains the state -> disturbance network: an option that shapes the
    representation would be ignored, so it is refused in one line instead."""
    rc = cli_main(["train", "--data", str(tmp_path / "none.npz"), "--drag", *flag,
                   "--out", str(tmp_path / "d")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and flag[0] in err and "not of the drag model" in err
    assert len(err.splitlines()) == 1 and not (tmp_path / "d").exists()
