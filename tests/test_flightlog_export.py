"""``simulate --export-log``: realistic defects (jitter, dropouts, latency, throttle, motor
lag) and ``metacal calibrate`` recovering the thrust map and the command delay from them."""

from __future__ import annotations

import numpy as np
import pytest

from metacal.cli import main
from metacal.formats import flightlog as fl
from metacal.formats.thrustmap import Calibration
from metacal.sim.logexport import CLEAN, LogDefects, export_log, export_thrust_map
from metacal.symbolic.params import GRAVITY, preset


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    d = tmp_path_factory.mktemp("export")
    assert main(["simulate", "--scenario", "lemniscate", "--mismatch", "none", "--track",
                 "imu", "--duration", "7.5", "--out", str(d / "sim"), "--export-log",
                 str(d / "log.npz")]) == 0
    return d


def test_export_defects(exported):
    raw = fl.read_arrays(exported / "log.npz")
    sim = dict(np.load(exported / "sim" / "log.npz"))
    steps = np.diff(raw["t"])
    assert "throttle" in raw and "thrust" not in raw and "rotor_thrust" not in raw
    assert np.ptp(steps[steps < 0.03]) > 1e-3                 # jittered time stamps
    assert raw["t"].shape[0] < sim["t"].shape[0]             # dropped samples
    log = fl.load_flight_log(exported / "log.npz")
    assert log.dt == pytest.approx(0.02) and (~log.valid).sum() >= 1
    assert fl.plausibility(log) == []
    # motion-capture latency: the exported position is the simulated one 20 ms earlier
    k = raw["t"].shape[0] // 2
    p_late = [np.interp(raw["t"][k] - 0.02, sim["t"], sim["p"][:, i]) for i in range(3)]
    np.testing.assert_allclose(raw["p"][k], p_late, atol=1e-9)


def test_export_clean_is_the_simulation(exported):
    sim = dict(np.load(exported / "sim" / "log.npz"))
    arrays, tm = export_log(sim, preset("paper"), CLEAN)
    assert tm is None
    for key in ("t", "p", "v", "q", "omega", "accel", "thrust"):
        np.testing.assert_allclose(arrays[key], sim[key], atol=1e-12)


def test_calibrate_recovers_map_and_delay(exported):
    cal_path = exported / "cal.toml"
    assert main(["calibrate", "--logs", str(exported / "log.npz"), "--vehicle", "paper",
                 "--out", str(cal_path)]) == 0
    cal = Calibration.load(cal_path)
    truth = export_thrust_map(preset("paper"), LogDefects())
    assert cal.thrust_map.hover_throttle == pytest.approx(truth.hover_throttle, abs=0.01)
    # the thrust follows the command by the 30 ms motor lag plus half a sample of hold
    assert 0.02 <= cal.thrust_map.delay <= 0.06
    u = np.linspace(0.35, 0.6, 11)
    err = cal.thrust_map.thrust(u) - truth.thrust(u)
    assert np.max(np.abs(err)) < 0.05 * preset("paper").mass * GRAVITY
    assert cal.fit["residual_rel"] < 0.03
    # a throttle-only log needs the calibration to be estimated on
    est = ["estimate", "--log", str(exported / "log.npz"), "--estimator", "do", "--out",
           str(exported / "est")]
    assert main(est) == 2
    assert main(est + ["--calibration", str(cal_path)]) == 0
