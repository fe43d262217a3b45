"""``metacal bench estimators``: cost of one step of each estimator, and its recovery from
bad samples.

Cost, per estimator: the plain ``casadi.Function`` call (interpreted, DM arguments), the
compiled Function through a bound buffer, and the batched Python wrapper
:meth:`Estimator.step` for a batch of one, in microseconds (median of repeated calls);
``compiled`` says whether the compiled Function was native code (false when
``METACAL_NO_COMPILE`` is set or no C compiler works: then it is the interpreted one). Every
estimator runs with the gains the shipped model carries for it and the track when it carries
some, else the built-in gains; ``gains`` names which.

Recovery, per estimator (:func:`recovery_metrics`): one closed-loop hover flight with the
paper's plant mismatch (DFBC, :data:`RECOVERY_DURATION` s) is logged once per measurement track
(IMU and velocity); the
estimator runs causally over the clean log and over three perturbed copies, each with one
event at :data:`EVENT_TIME` s:

- ``nan_burst``: 50 samples (1 s) of NaN velocity;
- ``spike``: one sample whose collective thrust is 1e6 N (rotor thrust 2.5e5 N each);
- ``gap``: 50 samples (1 s) missing entirely (every signal NaN).

The recovery time is the time from the end of the event until the estimation error (m/s^2,
RMS over a sliding 0.5 s window) returns within 2x the clean run's windowed error (floored
at :data:`ERROR_FLOOR`) and stays there to the end of the log; ``null`` when it never does. Also
reported: the peak error after the event. Writes ``DIR/results.json`` (``methods``, and
``recovery.tracks.<track>.<estimator>.<event>``).
"""

from __future__ import annotations

import time
from pathlib import Path

import casadi as ca
import numpy as np

from metacal.bench.provenance import save_results
from metacal.symbolic.estimators import Estimator
from metacal.symbolic.gains import DEFAULT_GAINS
from metacal.symbolic.measurement import Measurement
from metacal.symbolic.observers import ESTIMATOR_NAMES, NEEDS_MODEL
from metacal.symbolic.params import preset


def _median_us(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e6)


def _representation():
    """(representation, its name, its directory or None for the synthetic fallback)."""
    try:
        from metacal.symbolic import representation as rp

        path = rp.default_model_dir()
        return rp.load_representation(path), "shipped model", path
    except Exception:  # noqa: BLE001 - fall back to a synthetic basis of the same size
        class Synthetic:
            signals, history, k = ("v",), 3, 3
            z = ca.SX.sym("z", 12)
            W = np.random.default_rng(0).normal(size=(32, 12))
            phi = ca.Function("phi", [z], [ca.tanh(ca.mtimes(
                ca.DM(np.random.default_rng(1).normal(size=(3, 32))),
                ca.tanh(ca.mtimes(ca.DM(W), z))))])
        return Synthetic(), "synthetic 12-32-3 tanh MLP", None


def _gains(name: str, track: str, model_dir) -> tuple:
    """The gains ``name`` runs with on ``track``: the shipped model's own for it when it
    carries some (:func:`metacal.api.vehicles.estimator_gains`), else the built-in ones."""
    from metacal.api.vehicles import estimator_gains

    g, source = estimator_gains(name, track, None, model_dir) if model_dir else (None, "defaults")
    return (g or DEFAULT_GAINS), source


TRACKS = ("imu", "velocity")
RECOVERY_DURATION = 16.0     # s of logged hover flight
EVENT_TIME = 6.0             # s, start of the injected event
BURST = 50                   # samples of the NaN burst and of the gap (1 s at 50 Hz)
WINDOW = 25                  # samples of the sliding RMS window (0.5 s)
ERROR_FLOOR = 0.02           # m/s^2, lowest clean error the 2x criterion uses
EVENTS = ("nan_burst", "spike", "gap")


def recovery_log(params, track: str = "imu") -> dict:
    """The clean flight log of the recovery metric (module docstring), measurement ``track``."""
    from metacal.api.vehicles import controller
    from metacal.sim import scenarios
    from metacal.sim.runner import RunConfig, run_closed_loop
    from metacal.sim.sensors import SensorConfig, Sensors

    sc = scenarios.build_scenario("hover", params, "paper")
    cfg = RunConfig(duration=RECOVERY_DURATION, feedforward=False)
    log = run_closed_loop(params, sc.trajectory, controller("dfbc", params, cfg),
                          x0=sc.x0, config=cfg, mismatch=sc.mismatch, force=sc.force,
                          sensors=Sensors(SensorConfig(track=track)), seeds=np.array([0]))
    return log.flight_log(0)


def perturbed(log: dict, event: str, dt: float) -> tuple[dict, int]:
    """A copy of ``log`` with ``event`` injected; returns it and the index after the event."""
    out = {k: np.array(v, dtype=float, copy=True) for k, v in log.items()}
    k0 = int(round(EVENT_TIME / dt))
    if event == "nan_burst":
        out["v"][k0:k0 + BURST] = np.nan
        return out, k0 + BURST
    if event == "spike":
        out["rotor_thrust"][k0] = 2.5e5
        out["thrust"][k0] = 1e6
        return out, k0 + 1
    if event == "gap":
        for key in ("p", "v", "q", "omega", "accel", "rotor_thrust", "thrust"):
            if key in out:
                out[key][k0:k0 + BURST] = np.nan
        return out, k0 + BURST
    raise ValueError(event)


def _windowed_rms(err: np.ndarray) -> np.ndarray:
    """RMS of the last :data:`WINDOW` samples (inf while the window is incomplete or holds a
    non-finite error)."""
    out = np.full(len(err), np.inf)
    if len(err) >= WINDOW:
        win = np.lib.stride_tricks.sliding_window_view(np.asarray(err, dtype=float), WINDOW)
        rms = np.sqrt(np.mean(win ** 2, axis=1))
        out[WINDOW - 1:] = np.where(np.isfinite(rms), rms, np.inf)
    return out


def recovery_time(err: np.ndarray, clean: np.ndarray, k_end: int, dt: float) -> float | None:
    """Seconds from sample ``k_end`` until the windowed error ``err`` stays within twice the
    clean windowed error (floored at :data:`ERROR_FLOOR`) to the end; None if never.
    ``err``, ``clean``: (T,) error norms, m/s^2."""
    bound = 2.0 * np.maximum(_windowed_rms(clean), ERROR_FLOOR)
    bad = ~(_windowed_rms(err) <= bound)
    bad[:k_end] = False
    if bad[-1]:
        return None
    idx = np.flatnonzero(bad)
    k_ok = k_end if idx.size == 0 else idx[-1] + 1
    return float((k_ok - k_end) * dt)


def recovery_metrics(est, params, log: dict) -> dict:
    """Per event of the module docstring: recovery time (s) and peak error after the event
    (m/s^2) of estimator ``est`` on ``log`` (a flight log with ``d_true``)."""
    from metacal.api.logs import run_estimator_on_log
    from metacal.formats.flightlog import FlightLog

    dt = float(log["t"][1] - log["t"][0])

    def error(lg):
        arrays = {k: v for k, v in lg.items() if k != "mass"}
        fl = FlightLog(arrays, np.ones(arrays["t"].shape[0], bool), dt, float(lg["mass"]))
        d = run_estimator_on_log(est, fl, params)
        return np.linalg.norm(d - log["d_true"], axis=1)

    clean = error(log)
    out = {"clean_rmse": float(np.sqrt(np.mean(clean ** 2)))}
    for event in EVENTS:
        lg, k_end = perturbed(log, event, dt)
        err = error(lg)
        after = err[k_end:]
        out[event] = {"recovery_s": recovery_time(err, clean, k_end, dt),
                      "peak_error": float(np.max(np.where(np.isfinite(after), after, np.inf)))}
    return out


def _fmt_recovery(r: dict) -> str:
    t = "never" if r["recovery_s"] is None else f"{r['recovery_s']:.2f}"
    return f"{t} / {r['peak_error']:.3g}"


def bench_estimators(*, repeat: int = 2000, out: Path) -> dict:
    """Run the benchmark of the module docstring; writes ``out/results.json`` and returns
    its content."""
    from metacal.io import check_output_dir

    check_output_dir(out)
    params = preset("paper")
    rep, rep_name, rep_dir = _representation()
    rows = {}
    meas = Measurement(0.0, np.zeros((1, 3)), np.full((1, 3), 0.1), np.array([[1.0, 0, 0, 0]]),
                       np.zeros((1, 3)), np.array([[0.1, 0.0, 9.8]]))
    u = np.full((1, 4), params.hover_thrust)
    for name in ESTIMATOR_NAMES:
        if name == "vanilla-nn":
            continue
        g, source = _gains(name, "imu", rep_dir)
        est = Estimator(name, params, g, "imu",
                        representation=rep if name in NEEDS_MODEL else None)
        est.reset(1)
        fn = est.spec.step
        dm = [ca.DM(est.state[0]), ca.DM(np.r_[0, 0, 0, 0.1, 0.1, 0.1, 1, 0, 0, 0, 0, 0, 0,
                                              0.1, 0, 9.8]), ca.DM(u[0]), ca.DM(est.pvec[0]), 1]
        fn(*dm)
        est.step(meas, u)
        bf = est.batch_function(1)
        rows[name] = {
            "casadi_call_us": _median_us(lambda f=fn, a=dm: f(*a), repeat),
            "compiled_buffer_us": _median_us(bf.evaluate_buffers, repeat),
            "wrapper_step_us": _median_us(lambda e=est: e.step(meas, u), repeat),
            "n_state": est.spec.n_state, "instructions": int(fn.n_instructions()),
            "compiled": bool(bf.compiled), "gains": source,
        }
        r = rows[name]
        print(f"{name:15s} casadi {r['casadi_call_us']:7.1f} us  "
              f"compiled {r['compiled_buffer_us']:6.2f} us  "
              f"wrapper {r['wrapper_step_us']:6.1f} us  (state {r['n_state']})"
              + ("" if bf.compiled else "  [not compiled]"))
    recovery = {}
    for track in TRACKS:
        print(f"recovery ({track} track; hover, paper mismatch, event at {EVENT_TIME:g} s): "
              f"time back within 2x the clean error, s / peak error after, m/s^2")
        log = recovery_log(params, track)
        recovery[track] = {}
        for name in rows:
            g, source = _gains(name, track, rep_dir)
            est = Estimator(name, params, g, track,
                            representation=rep if name in NEEDS_MODEL else None)
            r = recovery[track][name] = recovery_metrics(est, params, log)
            r["gains"] = source
            cells = "  ".join(f"{ev} {_fmt_recovery(r[ev])}" for ev in EVENTS)
            print(f"  {name:15s} clean RMSE {r['clean_rmse']:.3f}  {cells}")
    res = {
        "methods": rows, "representation": rep_name, "repeat": repeat,
        "recovery": {"events": {"nan_burst": f"{BURST} samples of NaN velocity",
                                "spike": "one sample of 1e6 N collective thrust",
                                "gap": f"{BURST} samples with every signal missing"},
                     "event_time_s": EVENT_TIME, "duration_s": RECOVERY_DURATION,
                     "criterion": f"windowed ({WINDOW} samples) RMS error within 2x the clean "
                                  f"run's (floor {ERROR_FLOOR} m/s^2) until the end",
                     "tracks": recovery}}
    save_results(out / "results.json", res)
    return res
