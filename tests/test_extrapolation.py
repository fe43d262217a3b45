"""What the extrapolation recipe is made of: the linear block of the representation (``L0``:
features linear in the normalized window), the centered network input, the offset
augmentation, the wind-tunnel flights (metacal.sim.windtunnel) and the driver's splits."""

import json

import numpy as np
import pytest
import torch

from metacal import MetacalError
from metacal.symbolic import representation as rep
from metacal.training.meta import MLP

torch.set_num_threads(1)
SIGNALS, M = ("v", "thrust_acc"), 2           # n_z = 18, per axis 6


def _net(per_axis: bool, seed: int = 0) -> tuple[MLP, list | None]:
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    axes = rep.axis_indices(SIGNALS, M) if per_axis else None
    n_z = rep.signal_dim(SIGNALS) * (M + 1)
    n_in = len(axes[0]) if axes else n_z
    net = MLP([n_in, 8, 2], rng.normal(size=n_z), rng.uniform(0.5, 2, n_z), "tanh",
              constant_feature=True, axes=axes, prior=True, linear=1)
    return net, axes


@pytest.mark.parametrize("per_axis", [True, False])
def test_linear_block_torch_equals_casadi_far_outside_the_training_range(per_axis):
    net, axes = _net(per_axis)
    w = net.weights()
    fn = rep.build_phi(w, constant_feature=True, axes=axes)
    z = np.random.default_rng(1).normal(scale=50, size=(300, 18))   # far beyond x_std
    with torch.no_grad():
        ref = net(torch.from_numpy(z)).numpy()
    out = np.asarray(fn.map(300)(z.T)).T
    k = 3 * (2 + 1) + 1 if per_axis else 2 + 1 + 1
    assert out.shape == (300, k)
    np.testing.assert_allclose(out, ref, atol=1e-9, rtol=1e-12)


def test_linear_features_are_linear_in_the_normalized_window_per_axis():
    net, axes = _net(True)
    w = net.weights()
    fn = rep.build_phi(w, constant_feature=True, axes=axes)
    h = np.random.default_rng(2).normal(size=18)
    z1 = w["x_mean"] + w["x_std"] * h
    z2 = w["x_mean"] + w["x_std"] * 7.0 * h
    f1, f2 = (np.asarray(fn(z)).ravel() for z in (z1, z2))
    # features 6, 7, 8 are L0 h^x, L0 h^y, L0 h^z: they scale by 7; the tanh ones are bounded
    np.testing.assert_allclose(f2[6:9], 7.0 * f1[6:9], rtol=1e-12)
    np.testing.assert_allclose(f1[6:9], [w["L0"][0] @ h[idx] for idx in axes], rtol=1e-12)
    assert np.all(np.abs(f2[:6]) <= 1) and f2[9] == 1


def test_artifact_with_a_linear_block_round_trips_and_a_wrong_L0_is_refused(tmp_path):
    net, axes = _net(True)
    w = net.weights()
    meta = {"kind": "phi", "signals": list(SIGNALS), "history": M, "k": 10,
            "architecture": {"layers": [6, 8, 2], "activation": "tanh",
                             "output_activation": "tanh", "constant_feature": True,
                             "per_axis": True, "linear": 1}}
    rep.save_artifact(tmp_path / "m", w, meta)
    r = rep.load_representation(tmp_path / "m")
    z = np.random.default_rng(3).normal(scale=5, size=(20, 18))
    with torch.no_grad():
        np.testing.assert_allclose(r.features(z), net(torch.from_numpy(z)).numpy(), atol=1e-9)
    rep.save_artifact(tmp_path / "bad", {**w, "L0": w["L0"][:, :5]}, meta)
    with pytest.raises(MetacalError, match="L0"):
        rep.load_representation(tmp_path / "bad")
    no_block = {k: v for k, v in w.items() if k != "L0"}
    rep.save_artifact(tmp_path / "missing", no_block, meta)
    with pytest.raises(MetacalError, match="L0"):
        rep.load_representation(tmp_path / "missing")
    meta_bad = json.loads(json.dumps(meta))
    meta_bad["architecture"]["linear"] = -1
    rep.save_artifact(tmp_path / "neg", w, meta_bad)
    with pytest.raises(MetacalError, match="linear"):
        rep.load_representation(tmp_path / "neg")


def test_aero_force_is_rotor_and_body_drag_on_the_airspeed():
    from metacal.sim.windtunnel import RHO, aero_force

    x = np.zeros((2, 13))
    x[:, 6] = 1.0                                   # level
    x[1, 3] = 2.0                                   # moving at 2 m/s along x
    wind = np.array([[5.0, 0, 0], [5.0, 0, 0]])
    T = np.array([30.0, 15.0])
    cda, k_r = (0.04, 0.05, 0.06), 0.02
    f = aero_force(x, T, wind, cda, k_r)
    va = np.array([-5.0, -3.0])
    body = -0.5 * RHO * cda[0] * np.abs(va) * va
    np.testing.assert_allclose(f[:, 0], body - k_r * T * va, rtol=1e-12)
    np.testing.assert_allclose(f[:, 1:], 0, atol=1e-12)
    # tilted 90 deg about y: body z along world x, so the x airspeed is axial (no H-force)
    # and meets the vertical drag area
    x2 = x[:1].copy()
    x2[0, 6:10] = [np.cos(np.pi / 4), 0, np.sin(np.pi / 4), 0]
    f2 = aero_force(x2, T[:1], wind[:1], cda, k_r)
    np.testing.assert_allclose(f2[0], [0.5 * RHO * cda[2] * 25, 0, 0], atol=1e-9)


def test_tunnel_flights_push_downstream_harder_in_stronger_wind():
    from metacal.sim.windtunnel import TUNNEL_VEHICLE, simulate_tunnel

    means = []
    for cond in ("wind0", "wind7"):
        log = simulate_tunnel(TUNNEL_VEHICLE, cond, [0], duration=6.0)[0]
        assert "accel" not in log or log["accel"] is None
        means.append(log["d_true"][200:, 0].mean())
    assert abs(means[0]) < 0.2 and means[1] > 1.0
    with pytest.raises(MetacalError, match="unknown tunnel condition"):
        simulate_tunnel(TUNNEL_VEHICLE, "hurricane", [0])


def test_tunnel_motion_capture_velocity_noise_is_a_parameter():
    from metacal.sim.windtunnel import TUNNEL_VEHICLE, simulate_tunnel

    def roughness(**kw):   # the second difference of the logged velocity: its white noise
        log = simulate_tunnel(TUNNEL_VEHICLE, "wind0", [0], duration=3.0, **kw)[0]
        return np.std(np.diff(log["v"][50:], 2, axis=0))

    default, smooth = roughness(), roughness(vel_noise=0.003)
    assert default == pytest.approx(roughness(vel_noise=0.03))
    assert smooth < 0.2 * default


@pytest.mark.parametrize("per_axis", [True, False])
def test_centered_network_sees_only_the_window_shape_torch_equals_casadi(per_axis):
    torch.manual_seed(4)
    rng = np.random.default_rng(4)
    axes = rep.axis_indices(SIGNALS, M) if per_axis else None
    n_in = len(axes[0]) if axes else 18
    net = MLP([n_in, 8, 2], rng.normal(size=18), rng.uniform(0.5, 2, 18), "tanh",
              constant_feature=True, axes=axes, prior=True, linear=1, center=M + 1)
    w = net.weights()
    fn = rep.build_phi(w, constant_feature=True, axes=axes, center=M + 1)
    z = rng.normal(scale=20, size=(200, 18))
    with torch.no_grad():
        ref = net(torch.from_numpy(z)).numpy()
    out = np.asarray(fn.map(200)(z.T)).T
    np.testing.assert_allclose(out, ref, atol=1e-9, rtol=1e-12)
    # a constant added to every sample of one signal component (a level) changes only the
    # linear block, never the network's features
    shift = np.zeros(18)
    shift[0::6] = 3.0 * w["x_std"][0::6]          # v_x in each of the M + 1 samples
    out2 = np.asarray(fn.map(200)((z + shift).T)).T
    n_net = 6 if per_axis else 2
    np.testing.assert_allclose(out2[:, :n_net], out[:, :n_net], atol=1e-12)
    assert np.max(np.abs(out2[:, n_net:-1] - out[:, n_net:-1])) > 1e-3


def test_centered_artifact_round_trips(tmp_path):
    torch.manual_seed(5)
    rng = np.random.default_rng(5)
    axes = rep.axis_indices(SIGNALS, M)
    net = MLP([6, 8, 2], rng.normal(size=18), rng.uniform(0.5, 2, 18), "tanh",
              constant_feature=True, axes=axes, prior=True, linear=1, center=M + 1)
    meta = {"kind": "phi", "signals": list(SIGNALS), "history": M, "k": 10,
            "architecture": {"layers": [6, 8, 2], "activation": "tanh",
                             "output_activation": "tanh", "constant_feature": True,
                             "per_axis": True, "linear": 1, "centered": True}}
    rep.save_artifact(tmp_path / "m", net.weights(), meta)
    z = rng.normal(scale=5, size=(30, 18))
    with torch.no_grad():
        np.testing.assert_allclose(rep.load_representation(tmp_path / "m").features(z),
                                   net(torch.from_numpy(z)).numpy(), atol=1e-9)
    meta["architecture"]["centered"] = "yes"
    rep.save_artifact(tmp_path / "bad", net.weights(), meta)
    with pytest.raises(MetacalError, match="centered"):
        rep.load_representation(tmp_path / "bad")


def test_offset_augmentation_is_the_same_motion_under_an_extra_constant_force():
    from metacal.training.train import TrainConfig, offset_shift

    cfg = TrainConfig(signals=("v", "thrust_acc", "d_meas_prev"), history=2, offset=1.0)
    rng = np.random.default_rng(6)
    z, y_s, y_q = rng.normal(size=(50, 12, 27)), rng.normal(size=(50, 10, 3)), \
        rng.normal(size=(50, 3, 3))
    scale = np.array([0.5, 1.0, 2.0])
    z2, y_s2, y_q2 = offset_shift(cfg, scale, np.random.default_rng(7), z, y_s, y_q)
    c = (y_s2 - y_s)[:, :1]                                   # one offset per segment, axis
    np.testing.assert_allclose(y_s2 - y_s, np.broadcast_to(c, y_s.shape), atol=1e-12)
    np.testing.assert_allclose(y_q2 - y_q, np.broadcast_to(c, y_q.shape), atol=1e-12)
    w, w2 = z.reshape(50, 12, 3, 3, 3), z2.reshape(50, 12, 3, 3, 3)   # sample, signal, axis
    np.testing.assert_allclose(w2[:, :, :, 0], w[:, :, :, 0])         # v unchanged
    np.testing.assert_allclose(w2[:, :, :, 1] - w[:, :, :, 1],        # thrust_acc - c
                               -np.broadcast_to(c[:, :, None], w[:, :, :, 1].shape), atol=1e-12)
    np.testing.assert_allclose(w2[:, :, :, 2] - w[:, :, :, 2],        # d_meas_prev + c
                               np.broadcast_to(c[:, :, None], w[:, :, :, 2].shape), atol=1e-12)
    # the measurement identity d_meas = v_dot - g - thrust_acc is kept: their sum is unchanged
    np.testing.assert_allclose(w2[:, :, :, 1] + w2[:, :, :, 2], w[:, :, :, 1] + w[:, :, :, 2],
                               atol=1e-12)
    assert 0.3 < np.std(c[..., 0]) / 0.5 < 3 and np.std(c[..., 2]) > np.std(c[..., 0])
    off = TrainConfig(signals=cfg.signals, history=2)
    assert offset_shift(off, scale, rng, z, y_s, y_q)[0] is z


def test_driver_splits_hold_out_each_condition_or_the_stronger_ones():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / "real_logs_loco.py"
    spec = importlib.util.spec_from_file_location("real_logs_loco", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    logs = {c: [f"{c}-0.npz"] for c in ("wind0", "wind3p5", "wind7", "wind10")}
    loco = mod.folds(logs, "loco", [])
    assert [(n, te) for n, _, te in loco] == [(f"holdout-{c}", [c]) for c in logs]
    assert all(c not in tr for _, tr, te in loco for c in te)
    assert mod.folds(logs, "extrapolate", ["wind0", "wind3p5"]) == [
        ("extrapolate", ["wind0", "wind3p5"], ["wind7", "wind10"])]
    for bad in (["gale"], [], list(logs)):
        with pytest.raises(SystemExit, match="--train"):
            mod.folds(logs, "extrapolate", bad)
