"""``metacal calibrate`` on logs with known answers: it fits the in-air samples only, with a
robust loss, and refuses (exit 2, the reason) a fit that fails a quality gate; the in-air
test of :mod:`metacal.formats.inair`."""

from __future__ import annotations

import numpy as np
import pytest

from metacal.cli import main
from metacal.formats import flightlog as fl
from metacal.formats import inair
from metacal.formats.thrustmap import Calibration
from metacal.symbolic.params import GRAVITY

MASS = 0.83
C1, C2 = 10.0, 12.0            # N: the true map T = C1 u + C2 u^2
DT = 0.02


def _hover_u(c1=C1, c2=C2):
    mg = MASS * GRAVITY
    return (-c1 + np.sqrt(c1 * c1 + 4 * c2 * mg)) / (2 * c2)


def _flight(path, *, ground=(5.0, 5.0), fly=30.0, swing=0.12, delay=0.04, c=(C1, C2),
            noise=0.05, seed=0, in_air=None):
    """A throttle-only log: ``ground[0]`` s on the ground (throttle 0, specific force g,
    altitude 0), ``fly`` s in the air (throttle around hover, swinging by ``swing``, the
    specific force the delayed map implies), ``ground[1]`` s on the ground again."""
    rng = np.random.default_rng(seed)
    n0, n1, n2 = (int(round(x / DT)) for x in (ground[0], fly, ground[1]))
    T = n0 + n1 + n2
    t = np.arange(T) * DT
    u = np.zeros(T)
    k = np.arange(n1) * DT
    u_h = _hover_u(*c)
    u[n0:n0 + n1] = u_h + swing * (0.6 * np.sin(2 * np.pi * 0.3 * k)
                                   + 0.4 * np.sign(np.sin(2 * np.pi * 0.11 * k)))
    thrust = c[0] * u + c[1] * u * u
    thrust_late = np.interp(t - delay, t, thrust)
    az = np.full(T, GRAVITY)
    az[n0:n0 + n1] = thrust_late[n0:n0 + n1] / MASS
    az += noise * rng.standard_normal(T)
    z = np.zeros(T)
    z[n0:n0 + n1] = np.minimum(k, 2.0)             # climbs to 2 m
    arrays = {"t": t, "p": np.stack([0 * t, 0 * t, z], 1), "v": np.zeros((T, 3)),
              "q": np.tile([1.0, 0, 0, 0], (T, 1)), "omega": np.zeros((T, 3)),
              "throttle": np.clip(u, 0, 1), "accel": np.stack([0 * t, 0 * t, az], 1),
              "mass": MASS}
    if in_air is not None:
        arrays["in_air"] = in_air(t)
    fl.save_flight_log(path, arrays)
    return path


def _cal(tmp_path, log, *extra):
    out = tmp_path / "cal.toml"
    rc = main(["calibrate", "--logs", str(log), "--vehicle", "paper", "--out", str(out),
               *extra])
    return rc, out


def test_fits_the_air_not_the_ground(tmp_path, capsys):
    log = _flight(tmp_path / "f.npz")
    rc, out = _cal(tmp_path, log)
    assert rc == 0, capsys.readouterr().err
    cal = Calibration.load(out)
    tm = cal.thrust_map
    u = np.linspace(_hover_u() - 0.1, _hover_u() + 0.1, 9)
    truth = C1 * u + C2 * u * u
    assert np.max(np.abs(tm.thrust(u) - truth)) < 0.03 * MASS * GRAVITY
    assert tm.hover_throttle == pytest.approx(_hover_u(), abs=0.01)
    assert tm.delay == pytest.approx(0.04, abs=0.021)
    assert cal.fit["residual_rel"] < 0.03
    assert cal.fit["in_air_s"] == pytest.approx(30.0, abs=1.5)    # the ground left out
    assert all(g["passed"] for g in cal.fit["gates"].values())


def test_existing_file_is_not_overwritten(tmp_path, capsys):
    log = _flight(tmp_path / "f.npz")
    out = tmp_path / "cal.toml"
    out.write_text("# mine\n")
    rc, _ = _cal(tmp_path, log)
    assert rc == 2 and out.read_text() == "# mine\n"
    assert "exists: pass --force" in capsys.readouterr().err
    rc, _ = _cal(tmp_path, log, "--force")
    assert rc == 0 and Calibration.load(out).thrust_map.model == "quadratic"


@pytest.mark.parametrize("case, kwargs, args, reason", [
    ("no throttle variation", {"swing": 0.0}, [], "too little excitation"),
    ("barely flew", {"fly": 2.0}, [], "the logs barely flew"),
    ("delay beyond the range", {"delay": 0.3}, ["--max-delay", "0.1"],
     "at the edge of the search range"),
    ("thrust falls with throttle", {"c": (60.0, -100.0), "swing": 0.15,
                                    "in_air": lambda t: (t >= 5) & (t < 35)}, [],
     "physically impossible curve"),
    ("unexplained thrust", {"noise": 8.0}, ["--thrust-map", "hover"], "of m g unexplained"),
])
def test_quality_gates_refuse(tmp_path, capsys, case, kwargs, args, reason):
    log = _flight(tmp_path / "f.npz", **kwargs)
    rc, out = _cal(tmp_path, log, *args)
    err = capsys.readouterr().err
    assert rc == 2 and reason in err and "calibration refused" in err, (case, err)
    assert err.count("\n") == 1 and not out.exists()
    # --force keeps it and says so in the file
    rc, out = _cal(tmp_path, log, *args, "--force")
    assert rc == 0
    assert any(reason in f for f in Calibration.load(out).fit["forced"])


def test_stored_land_detector_is_used(tmp_path):
    """A stored in-air flag (a land detector that says in air only for 10 s of the 30 s
    flight) is what calibrate fits: its in-air time follows the flag."""
    log = _flight(tmp_path / "f.npz", in_air=lambda t: (t >= 10) & (t < 20))
    rc, out = _cal(tmp_path, log)
    assert rc == 0
    assert Calibration.load(out).fit["in_air_s"] == pytest.approx(10.0, abs=0.1)


def test_in_air_test_known_segments():
    t = np.arange(0, 30, DT)
    u = np.where((t >= 5) & (t < 20), 0.45, 0.0)
    u[(t >= 22) & (t < 22.5)] = 0.45                   # a 0.5 s blip: not a flight
    u[(t >= 24) & (t < 28)] = 0.45                     # spins up on the ground, no climb
    z = np.where((t >= 5) & (t < 20), 1.0, 0.0)
    z[(t >= 5) & (t < 6)] = t[(t >= 5) & (t < 6)] - 5
    mask, how = inair.detect_in_air(t, z, throttle=u)
    assert "thrust test" in how
    assert mask[(t >= 5) & (t < 20)].all() and not mask[(t < 5) | (t >= 20)].any()
    # hysteresis: a dip below ENTER but above EXIT stays in the air
    u2 = u.copy()
    u2[(t >= 10) & (t < 10.5)] = 0.45 * 0.4
    assert inair.detect_in_air(t, z, throttle=u2)[0][(t >= 5) & (t < 20)].all()
    # a land detector that says "in air" from the spool-up: the ground contact is trimmed
    det = (t >= 3) & (t < 20)
    az = np.full(t.shape, GRAVITY)
    mask, how = inair.detect_in_air(t, z, throttle=u, accel_z=az, detector=det)
    assert not mask[t < 5].any() and mask[(t >= 5.5) & (t < 19.5)].all()


def test_auto_map_takes_the_hover_map_when_the_throttle_barely_moves(tmp_path, capsys):
    """The default ``--thrust-map auto`` fits the quadratic map with enough excitation (the
    first test) and the hover map with too little for a curvature, and says which; an
    explicit ``--thrust-map quadratic`` is refused on the same log."""
    log = _flight(tmp_path / "f.npz", swing=0.04)
    rc, out = _cal(tmp_path, log)
    printed = capsys.readouterr().out
    assert rc == 0
    cal = Calibration.load(out)
    assert cal.thrust_map.model == "hover" and "auto: hover" in cal.fit["model_choice"]
    assert "thrust-map auto: hover (in-air throttle span" in printed
    assert cal.thrust_map.hover_throttle == pytest.approx(_hover_u(), abs=0.01)
    out.unlink()
    rc, _ = _cal(tmp_path, log, "--thrust-map", "quadratic")
    assert rc == 2 and "try --thrust-map hover" in capsys.readouterr().err
    log = _flight(tmp_path / "g.npz")
    rc, out = _cal(tmp_path, log, "--force")
    assert rc == 0 and "auto: quadratic" in Calibration.load(out).fit["model_choice"]


def test_a_gap_in_the_throttle_gives_no_thrust_instead_of_zero():
    """A missing command (NaN throttle, a gap of the log) is no thrust on the grid -- there
    and where the delayed time reaches it -- never a zero thrust that reads as a free fall."""
    from metacal.formats.thrustmap import ThrustMap

    tm = ThrustMap(model="hover", hover_throttle=0.5, mass=1.0, delay=0.05)
    t = np.arange(100) * 0.02
    thr = np.full(100, 0.5)
    thr[40:45] = np.nan
    T = tm.thrust_on_grid(t, thr)
    gap = np.isnan(T)
    # the delayed time t - 0.05 lies in [t_39, t_45] for the samples 42 .. 47
    assert np.array_equal(np.flatnonzero(gap), np.arange(42, 48))
    np.testing.assert_allclose(T[~gap], GRAVITY)
    assert np.all(np.isnan(tm.thrust_on_grid(t, np.full(100, np.nan))))
    no_delay = ThrustMap(model="hover", hover_throttle=0.5, mass=1.0)
    assert np.array_equal(np.flatnonzero(np.isnan(no_delay.thrust_on_grid(t, thr))),
                          np.arange(40, 45))
    # what the log commands apply: the calibrated log carries the same gaps
    from metacal.formats.flightlog import FlightLog
    from metacal.formats.thrustmap import apply_calibration

    arrays = {"t": t, "throttle": thr, "v": np.zeros((100, 3))}
    log = apply_calibration(FlightLog(arrays, np.isfinite(thr), 0.02, 1.0),
                            Calibration(thrust_map=tm))
    assert np.array_equal(np.isnan(log["thrust"]), gap)
