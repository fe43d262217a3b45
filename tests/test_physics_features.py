"""The physics features of the representation (metacal.symbolic.physics_features): their values,
torch = CasADi far outside the training range, the artifact round trip and the refusals."""

import json

import casadi as ca
import numpy as np
import pytest
import torch

from metacal import MetacalError
from metacal.symbolic import physics_features as pf
from metacal.symbolic import representation as rep
from metacal.training.meta import MLP

torch.set_num_threads(1)
SIGNALS, M = ("v", "thrust_acc"), 2           # n_z = 18, per axis 6
GROUPS = ("drag", "rotor", "thrust")


def _net(seed: int = 0, groups=GROUPS) -> tuple[MLP, list, tuple]:
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    axes = rep.axis_indices(SIGNALS, M)
    n_z = rep.signal_dim(SIGNALS) * (M + 1)
    at = rep.physics_at(SIGNALS, M)
    n_p = pf.n_physics(groups)
    net = MLP([len(axes[0]), 8, 2], rng.normal(size=n_z), rng.uniform(0.5, 2, n_z), "tanh",
              constant_feature=True, axes=axes, prior=True, linear=1, physics=groups,
              physics_at=at, p_mean=rng.normal(size=n_p), p_std=rng.uniform(0.5, 2, n_p))
    return net, axes, at


def test_values_at_hover_and_tilted():
    v, a = ca.DM([1.0, 2.0, 3.0]), ca.DM([0.0, 0.0, 9.0])
    out = np.asarray(pf.physics_raw(v, a, GROUPS)).ravel()
    norm = np.sqrt(81 + pf.SOFTENING)
    perp = np.array([1.0, 2.0, 3.0 - 3.0 * 81 / norm ** 2])     # b3 = a / |a|_s
    np.testing.assert_allclose(out[:3], perp, rtol=1e-12)
    np.testing.assert_allclose(out[3:6], norm * perp / pf.G0, rtol=1e-12)
    np.testing.assert_allclose(out[6], norm / pf.G0, rtol=1e-12)
    # tilted 30 deg about x: the velocity along the thrust axis has no rotor-plane part
    b3 = np.array([0.0, -np.sin(np.pi / 6), np.cos(np.pi / 6)])
    along = np.asarray(pf.physics_raw(ca.DM(2 * b3), ca.DM(1e4 * b3), ("drag",))).ravel()
    np.testing.assert_allclose(along, 0.0, atol=1e-6)
    # only the groups asked for, in basis order whatever the order given
    assert pf.check_groups(("thrust", "drag")) == ("drag", "thrust")


def test_torch_equals_casadi_far_outside_the_training_range():
    net, axes, at = _net()
    fn = rep.build_phi(net.weights(), constant_feature=True, axes=axes, physics=GROUPS,
                       physics_at=at)
    z = np.random.default_rng(1).normal(scale=50, size=(300, 18))
    with torch.no_grad():
        ref = net(torch.from_numpy(z)).numpy()
    out = np.asarray(fn.map(300)(z.T)).T
    assert out.shape == (300, 3 * 3 + 7 + 1)
    np.testing.assert_allclose(out, ref, atol=1e-9, rtol=1e-12)


def test_physics_features_grow_with_the_velocity():
    """They extrapolate: doubling the velocity of the window doubles the normalized drag
    features' distance from their mean, while the tanh features stay bounded."""
    net, axes, at = _net()
    w = net.weights()
    fn = rep.build_phi(w, constant_feature=True, axes=axes, physics=GROUPS, physics_at=at)
    z = np.zeros(18)
    z[at[1]] = [0.5, -0.3, 9.8]
    z[at[0]] = [3.0, -1.0, 0.5]
    f1 = np.asarray(fn(z)).ravel()
    z[at[0]] *= 20
    f2 = np.asarray(fn(z)).ravel()
    d1, d2 = (f[9:12] * w["p_std"][:3] + w["p_mean"][:3] for f in (f1, f2))
    np.testing.assert_allclose(d2, 20 * d1, rtol=1e-12)
    assert np.all(np.abs(f2[:6]) <= 1)


def _meta(k=17, groups=GROUPS):
    return {"kind": "phi", "signals": list(SIGNALS), "history": M, "k": k,
            "architecture": {"layers": [6, 8, 2], "activation": "tanh",
                             "output_activation": "tanh", "constant_feature": True,
                             "per_axis": True, "linear": 1, "physics": list(groups)}}


def test_artifact_round_trips_and_bad_physics_is_refused(tmp_path):
    net, _, _ = _net()
    w = net.weights()
    rep.save_artifact(tmp_path / "m", w, _meta())
    r = rep.load_representation(tmp_path / "m")
    z = np.random.default_rng(3).normal(scale=5, size=(20, 18))
    with torch.no_grad():
        np.testing.assert_allclose(r.features(z), net(torch.from_numpy(z)).numpy(), atol=1e-9)
    cases = {
        "nostats": ({k: v for k, v in w.items() if k != "p_std"}, _meta(), "p_mean and p_std"),
        "badstd": ({**w, "p_std": -w["p_std"]}, _meta(), "p_std > 0"),
        "group": (w, _meta(groups=("drag", "wind")), "choose distinct groups"),
        "count": ({k: v for k, v in w.items() if k != "theta0"}, _meta(k=18), "multiple of 3"),
        "stray": (w, {**_meta(), "architecture": {**_meta()["architecture"], "physics": []}},
                  "without physics"),
    }
    for name, (weights, meta, msg) in cases.items():
        rep.save_artifact(tmp_path / name, weights, json.loads(json.dumps(meta)))
        with pytest.raises(MetacalError, match=msg):
            rep.load_representation(tmp_path / name)
    meta = _meta()
    meta["signals"] = ["v", "d_meas_prev"]
    rep.save_artifact(tmp_path / "signals", w, meta)
    with pytest.raises(MetacalError, match="need the signals v and thrust_acc"):
        rep.load_representation(tmp_path / "signals")


def test_train_config_counts_the_physics_features_in_k():
    from metacal.training.train import TrainConfig

    TrainConfig(signals=SIGNALS, history=M, k=17, constant_feature=True, per_axis=True,
                linear=1, physics=GROUPS)
    with pytest.raises(MetacalError, match=r"- 7 \(physics\)"):
        TrainConfig(signals=SIGNALS, history=M, k=16, constant_feature=True, per_axis=True,
                    linear=1, physics=GROUPS)
    with pytest.raises(MetacalError, match="need the signals"):
        TrainConfig(signals=("v",), history=M, k=11, constant_feature=True, per_axis=True,
                    physics=GROUPS)
