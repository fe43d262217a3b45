import json

import numpy as np
import pytest

from metacal import MetacalError
from metacal.cli import main as cli_main
from metacal.formats.dataset import load_dataset, save_dataset
from metacal.sim import datagen
from metacal.sim.datagen import DatagenConfig, preset_config
from metacal.sim.disturbances import FourierForce, GridForce, GustForce, PendulumForce, SumForce


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    cfg = preset_config("meta-learn", rollouts=6, seed=3, duration=(1.0, 2.0))
    path = tmp_path_factory.mktemp("data") / "small.npz"
    save_dataset(path, datagen.generate(cfg))
    return cfg, path


def test_force_signals_vectorized_and_tabulated_agree():
    rng = np.random.default_rng(0)
    B = 5
    sig = SumForce(FourierForce.random(rng, B, [2, 2, 1, 0.5], [0.1, 0.25, 0.5]),
                   PendulumForce(rng.uniform(0, 0.1, B), rng.uniform(0.3, 1, B),
                                 rng.uniform(-0.4, 0.4, (B, 2)), rng.uniform(0, 6, (B, 2)),
                                 rng.uniform(0, 0.1, B)),
                   GustForce.random(rng, B, 3.0, 0.5, 1.0))
    ts = np.array([0.0, 0.013, 0.5, 1.7, 2.99])
    np.testing.assert_allclose(sig.sample(ts), np.stack([sig(t) for t in ts]), atol=1e-12)
    grid = GridForce.from_signal(sig, 3.0, 0.005)
    for t in np.arange(0, 3.0, 0.005):
        np.testing.assert_allclose(grid(t), sig(t), atol=1e-12)


def test_pendulum_force_is_weight_at_rest_and_swings_at_natural_frequency():
    m, L = 0.1, 0.5
    p = PendulumForce([m], [L], [[0.0, 0.0]], [[0.0, 0.0]], [0.0])
    np.testing.assert_allclose(p(1.23)[0], [0, 0, -m * 9.81], atol=1e-12)
    p = PendulumForce([m], [L], [[0.2, 0.0]], [[0.0, 0.0]], [0.0])
    period = 2 * np.pi / np.sqrt(9.81 / L)
    np.testing.assert_allclose(p(0.3)[0], p(0.3 + period)[0], atol=1e-12)
    assert p(period / 4)[0, 0] > 0 > p(3 * period / 4)[0, 0]


def test_gusts_have_requested_std_and_are_smooth():
    g = GustForce.random(np.random.default_rng(1), 400, 30.0, std=0.7, cutoff=0.5)
    assert abs(g.grid.std() - 0.7) < 0.05
    step = np.sqrt(np.mean(np.diff(g.grid, axis=1) ** 2))
    assert step < 0.05 * 0.7   # second-order: increments O(dt), not O(sqrt(dt))


def test_dataset_contents_and_measured_labels(small):
    cfg, path = small
    d = load_dataset(path)
    B, T = d.rollouts, d["t"].shape[0]
    assert B == 6 and d.config == json.loads(json.dumps(cfg.to_dict()))
    assert np.all((d["length"] >= 50) & (d["length"] <= T))
    # d_meas = from_imu(q_k, accel_k, thrust_{k-1}, m): error is the accelerometer noise only
    err = (d["d_meas"] - d["d_true"])[:, :40]
    assert 0.1 < np.sqrt(np.mean(err**2)) < 0.35
    np.testing.assert_array_equal(d["thrust_prev"][:, 1:], d["thrust"][:, :-1])


def test_ideal_track_labels_are_exact():
    cfg = preset_config("shifted", rollouts=3, seed=5, duration=(1.0, 1.0), track="ideal")
    d = datagen.generate(cfg)
    np.testing.assert_allclose(d["d_meas"], d["d_true"], atol=1e-9)


def test_generation_is_deterministic_and_randomizes_per_rollout():
    cfg = preset_config("meta-learn", rollouts=4, seed=9, duration=(0.5, 0.5))
    a, b = datagen.generate(cfg), datagen.generate(cfg)
    np.testing.assert_array_equal(a["d_true"], b["d_true"])
    assert len(np.unique(a["plant_mass"])) == 4
    assert np.all(np.abs(a["plant_mass"] / 0.83 - 1) <= 0.3)


def test_config_rejects_unknown_keys_and_bad_values():
    with pytest.raises(MetacalError, match="unknown datagen config keys"):
        DatagenConfig.from_dict({"rollouts": 3, "wind": 1})
    with pytest.raises(MetacalError):
        preset_config("nope")
    with pytest.raises(MetacalError):
        DatagenConfig(p_gust=1.5)


def test_corrupt_and_mismatched_datasets_rejected(small, tmp_path):
    _, path = small
    bad = tmp_path / "bad.npz"
    bad.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(MetacalError, match="not a readable"):
        load_dataset(bad)
    data = dict(np.load(path))
    data["version"] = np.array(99)
    np.savez(tmp_path / "v.npz", **data)
    with pytest.raises(MetacalError, match="version"):
        load_dataset(tmp_path / "v.npz")
    data = dict(np.load(path))
    data["v"] = data["v"][:, :-1]
    np.savez(tmp_path / "s.npz", **data)
    with pytest.raises(MetacalError, match="shape"):
        load_dataset(tmp_path / "s.npz")
    np.savez(tmp_path / "o.npz", force=np.zeros((3, 3)))
    with pytest.raises(MetacalError, match="not a metacal dataset"):
        load_dataset(tmp_path / "o.npz")
    for p in (bad, tmp_path / "v.npz"):
        assert len(str(pytest.raises(MetacalError, load_dataset, p).value).splitlines()) == 1


def test_failed_datagen_leaves_existing_file_intact(tmp_path, monkeypatch, capsys):
    out = tmp_path / "d.npz"
    out.write_bytes(b"previous")

    def broken_savez(file, **arrays):
        with open(file, "wb") as f:
            f.write(b"half")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", broken_savez)
    with pytest.raises(OSError):
        datagen.run_datagen(preset_config("meta-learn", rollouts=2, duration=(0.2, 0.2)), out)
    assert out.read_bytes() == b"previous"
    assert [p.name for p in tmp_path.iterdir()] == ["d.npz"]


def test_datagen_cli(tmp_path, capsys):
    out = tmp_path / "x.npz"
    assert cli_main(["datagen", "--preset", "shifted", "--rollouts", "2", "--seed", "1",
                     "--out", str(out)]) == 0
    d = load_dataset(out)
    assert d.rollouts == 2 and d.config["preset"] == "shifted" and d.config["seed"] == 1
    assert cli_main(["datagen", "--preset", "shifted", "--out", str(tmp_path / "x.txt")]) == 2
    assert "error" in capsys.readouterr().err


def test_mujoco_preset_dataset_records_plant_and_loads(tmp_path):
    """The payload preset on the MuJoCo scene: same format; the payload's weight shows in
    d_true: at the start, from rest at hover thrust, vehicle and taut-cable payload fall
    together at a = -m_p g / (m + m_p)."""
    cfg = preset_config("payload", rollouts=2, seed=1, duration=(1.0, 1.0), mass_error=0.0,
                        p_drag=0.0, fourier_bounds=(0.0, 0.0, 0.0, 0.0), att_perturb_deg=0.0,
                        vel_perturb=0.0, rate_perturb=0.0)
    path = tmp_path / "payload.npz"
    save_dataset(path, datagen.generate(cfg))
    ds = load_dataset(path)
    with np.load(path) as raw:
        conf = json.loads(str(raw["config"]))
        d_true = raw["d_true"]
    assert conf["plant"] == "mujoco" and conf["scene"] == "payload"
    assert ds is not None
    # payload 0.1 kg (initial swing up to 10 deg changes this by < 2 %)
    assert d_true[:, 0, 2] == pytest.approx(-0.1 * 9.81 / (0.83 + 0.1), rel=0.02)
    with pytest.raises(MetacalError, match="needs --plant mujoco"):
        preset_config("wind", plant="casadi")
