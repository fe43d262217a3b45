"""``metacal bench estimators``: cost of one step of each estimator.

Per estimator: the plain ``casadi.Function`` call (interpreted, DM arguments), the compiled
Function through a bound buffer, and the batched Python wrapper :meth:`Estimator.step` for a
batch of one, in microseconds (median of repeated calls). Writes ``DIR/results.json``.
"""

from __future__ import annotations

import time
from pathlib import Path

import casadi as ca
import numpy as np

from metacal.io import save_json
from metacal.symbolic.estimators import Estimator
from metacal.symbolic.gains import DEFAULT_GAINS
from metacal.symbolic.measurement import Measurement
from metacal.symbolic.observers import ESTIMATOR_NAMES, NEEDS_MODEL
from metacal.symbolic.params import preset


def add_arguments(p) -> None:
    from metacal.cli.datagen import _positive_int

    p.add_argument("--repeat", type=_positive_int, default=2000,
                   help="timed calls per estimator (>= 1)")
    p.add_argument("--out", type=Path, default=Path("results/bench_estimators"))


def _median_us(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e6)


def _representation():
    try:
        from metacal.symbolic import representation as rp

        return rp.load_representation(rp.default_model_dir()), "shipped model"
    except Exception:  # noqa: BLE001 - fall back to a synthetic basis of the same size
        class Synthetic:
            signals, history, k = ("v",), 3, 3
            z = ca.SX.sym("z", 12)
            W = np.random.default_rng(0).normal(size=(32, 12))
            phi = ca.Function("phi", [z], [ca.tanh(ca.mtimes(
                ca.DM(np.random.default_rng(1).normal(size=(3, 32))),
                ca.tanh(ca.mtimes(ca.DM(W), z))))])
        return Synthetic(), "synthetic 12-32-3 tanh MLP"


def run(args) -> int:
    from metacal.io import check_output_dir

    check_output_dir(args.out)
    params = preset("paper")
    rep, rep_name = _representation()
    rows = {}
    meas = Measurement(0.0, np.zeros((1, 3)), np.full((1, 3), 0.1), np.array([[1.0, 0, 0, 0]]),
                       np.zeros((1, 3)), np.array([[0.1, 0.0, 9.8]]))
    u = np.full((1, 4), params.hover_thrust)
    for name in ESTIMATOR_NAMES:
        if name == "vanilla-nn":
            continue
        est = Estimator(name, params, DEFAULT_GAINS, "imu",
                        representation=rep if name in NEEDS_MODEL else None)
        est.reset(1)
        fn = est.spec.step
        dm = [ca.DM(est.state[0]), ca.DM(np.r_[0, 0, 0, 0.1, 0.1, 0.1, 1, 0, 0, 0, 0, 0, 0,
                                              0.1, 0, 9.8]), ca.DM(u[0]), ca.DM(est.pvec[0]), 1]
        fn(*dm)
        est.step(meas, u)
        bf = est._step._by_batch[1]
        rows[name] = {
            "casadi_call_us": _median_us(lambda f=fn, a=dm: f(*a), args.repeat),
            "compiled_buffer_us": _median_us(bf._eval, args.repeat),
            "wrapper_step_us": _median_us(lambda e=est: e.step(meas, u), args.repeat),
            "n_state": est.spec.n_state, "instructions": int(fn.n_instructions()),
        }
        r = rows[name]
        print(f"{name:15s} casadi {r['casadi_call_us']:7.1f} us  "
              f"compiled {r['compiled_buffer_us']:6.2f} us  "
              f"wrapper {r['wrapper_step_us']:6.1f} us  (state {r['n_state']})")
    save_json(args.out / "results.json", {"methods": rows, "representation": rep_name,
                                          "repeat": args.repeat})
    return 0
