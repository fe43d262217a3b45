"""Mixtures of data-generation distributions (``datagen --preset broad``, sim/datamix.py)."""

import subprocess
import sys

import numpy as np
import pytest

from metacal import MetacalError
from metacal.formats.dataset import load_dataset, save_dataset
from metacal.sim import datamix
from metacal.sim.datagen import generate, preset_config
from metacal.symbolic import dmeas
from metacal.symbolic.params import preset

MIX = ("crazyflie:batch:velocity", "paper:batch:imu", "large:batch:imu")


@pytest.fixture(scope="module")
def mixed(tmp_path_factory):
    cfg = preset_config("broad", mix=MIX, rollouts=7, seed=4, duration=(1.0, 2.0))
    path = tmp_path_factory.mktemp("mix") / "mix.npz"
    save_dataset(path, generate(cfg))
    return cfg, load_dataset(path)


def test_broad_preset_covers_vehicles_plants_and_both_tracks():
    cfg = preset_config("broad")
    parts = [datamix.parse_component(c) for c in cfg.mix]
    assert {p[0] for p in parts} == {"paper", "crazyflie", "large"}
    assert {p[1] for p in parts} == {"batch", "payload", "wind"}
    # every vehicle and scene on both tracks
    assert {p[2] for p in parts} == {"imu", "velocity"}
    assert {p[:2] for p in parts if p[2] == "imu"} == {p[:2] for p in parts if p[2] != "imu"}
    comps = datamix.component_configs(cfg)
    assert sum(c.rollouts for c in comps) == cfg.rollouts
    assert len({c.seed for c in comps}) == len(comps)      # one seed per component
    # weight 0.2 against 1: a sixth of the rollouts on the velocity track
    assert [c.rollouts for c in comps if c.track == "imu"] == [166] * 5
    assert [c.rollouts for c in comps if c.track == "velocity"] == [34] * 5


def test_rollout_counts_follow_the_weights():
    assert list(datamix.rollout_counts([1, 1, 1], 7)) == [3, 2, 2]
    assert list(datamix.rollout_counts([1, 0.2], 14)) == [11, 3]   # 1 + 10, 1 + 2
    assert list(datamix.rollout_counts([5, 1e-6], 3)) == [2, 1]   # at least one each
    for w, n in (([0.3, 2.0, 1.1], 17), ([1] * 5, 5), ([0.2] * 4 + [1], 101)):
        c = datamix.rollout_counts(w, n)
        assert c.sum() == n and c.min() >= 1


def test_component_forces_scale_with_vehicle_mass():
    cfg = preset_config("broad", mix=MIX, rollouts=7)
    comps = datamix.component_configs(cfg)
    assert [c.rollouts for c in comps] == [3, 2, 2]
    for c in comps:
        s = preset(c.vehicle).mass / datamix.REFERENCE_MASS
        np.testing.assert_allclose(c.fourier_bounds, np.array(cfg.fourier_bounds) * s)
        np.testing.assert_allclose(c.gust_std, np.array(cfg.gust_std) * s)
        np.testing.assert_allclose(c.payload_mass, np.array(cfg.payload_mass) * s)
        assert not c.mix and c.plant == "casadi"
    scene = datamix.component_configs(preset_config("broad", mix=("paper:wind:imu",),
                                                    rollouts=1))[0]
    assert (scene.plant, scene.scene, scene.p_payload, scene.p_gust) == ("mujoco", "wind", 0, 0)


def test_mixture_dataset_has_per_rollout_mass_track_and_thrust_acc(mixed):
    cfg, d = mixed
    comps = datamix.component_configs(cfg)
    comp = d["component"]
    assert d.rollouts == 7 and str(d["track"]) == "mixed"
    assert list(np.bincount(comp)) == [c.rollouts for c in comps]
    np.testing.assert_allclose(d["mass"], [preset(comps[i].vehicle).mass for i in comp])
    with pytest.raises(MetacalError, match="one mass per rollout"):
        _ = d.mass
    valid = np.arange(d["t"].shape[0])[None] < d["length"][:, None]
    for b in range(d.rollouts):
        # thrust_acc uses each rollout's own nominal mass
        m = preset(comps[comp[b]].vehicle).mass
        want = dmeas.thrust_acceleration(d["q"][b], d["thrust_prev"][b], m)
        np.testing.assert_allclose(d["thrust_acc"][b], want, rtol=1e-12)
        imu = comps[comp[b]].track == "imu"
        assert np.isfinite(d["accel"][b][valid[b]]).all() == imu
        assert np.isnan(d["accel"][b][valid[b]]).all() == (not imu)


def test_mixture_is_deterministic_and_components_equal_their_own_runs(mixed):
    cfg, d = mixed
    comps = datamix.component_configs(cfg)
    own = generate(comps[1])
    sel = d["component"] == 1
    T = own["t"].shape[0]
    np.testing.assert_array_equal(d["d_meas"][sel][:, :T], own["d_meas"])
    np.testing.assert_array_equal(d["length"][sel], own["length"])
    again = generate(cfg)
    np.testing.assert_array_equal(again["d_true"], d["d_true"])


@pytest.mark.parametrize("kw, match", [
    (dict(track="imu"), "sets the sensing track per component"),
    (dict(plant="mujoco"), "sets the plant per component"),
    (dict(rollouts=2), "at least one rollout per component"),
    (dict(mix=("paper:batch",)), "must be 'vehicle:scene:track"),
    (dict(mix=("paper:batch:imu:0",)), "the weight must be a positive number"),
    (dict(mix=("paper:batch:imu:x",)), "the weight must be a positive number"),
    (dict(mix=("heavy:batch:imu",)), "unknown vehicle 'heavy'"),
    (dict(mix=("paper:push:imu",)), "unknown scene 'push'"),
    (dict(mix=("paper:batch:gps",)), "unknown track 'gps'"),
])
def test_bad_mixture_is_one_line_error(kw, match):
    with pytest.raises(MetacalError, match=match) as exc:
        preset_config("broad", **{"mix": MIX, **kw})
    assert len(str(exc.value).splitlines()) == 1


def test_single_distribution_refuses_the_mixed_track():
    with pytest.raises(MetacalError, match="unknown sensing track 'mixed'"):
        preset_config("meta-learn", track="mixed")


def test_cli_broad_with_track_exits_2_and_writes_nothing(tmp_path):
    out = tmp_path / "b.npz"
    res = subprocess.run([sys.executable, "-m", "metacal", "datagen", "--preset", "broad",
                          "--track", "velocity", "--out", str(out)],
                         capture_output=True, text=True)
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert "per component" in res.stderr and not out.exists()


def test_dataset_mass_of_wrong_shape_is_refused(mixed, tmp_path):
    cfg, d = mixed
    arrays = {k: v for k, v in d.arrays.items() if k not in ("thrust_acc", "d_meas_prev")}
    for bad in (np.ones(3), -d["mass"], np.array("heavy")):
        save_dataset(tmp_path / "m.npz", {**arrays, "mass": bad})
        with pytest.raises(MetacalError, match="mass must be a positive number"):
            load_dataset(tmp_path / "m.npz")


def test_broad_preset_reaches_the_force_ranges_of_the_benchmark_presets():
    """The shipped broad model's data reaches every simulated preset's constant force, highest
    frequency and gust range (docs/simulation.md), so that the `shifted` check of that model
    (tests/test_shipped_model.py) is one of held-out draws, not of a band it never saw."""
    broad = preset_config("broad")
    for name in ("meta-learn", "shifted"):
        other = preset_config(name)
        assert broad.fourier_bounds[0] >= other.fourier_bounds[0], name     # constant force
        assert max(broad.fourier_freqs) >= max(other.fourier_freqs), name
        assert min(broad.fourier_freqs) <= min(other.fourier_freqs), name
        top = broad.fourier_bounds[1 + int(np.argmax(broad.fourier_freqs))]
        assert top >= other.fourier_bounds[1 + int(np.argmax(other.fourier_freqs))], name
        assert broad.gust_std[0] <= other.gust_std[0] and broad.gust_std[1] >= other.gust_std[1]
        assert (broad.gust_cutoff[0] <= other.gust_cutoff[0]
                and broad.gust_cutoff[1] >= other.gust_cutoff[1]), name
