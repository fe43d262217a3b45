"""``metacal bench mpc --acados PYTHON``: metacal's MPC against acados on the same problem, in
one run.

PYTHON is an interpreter that has ``acados_template`` (``make acados`` creates
``.venv-acados``). The problem goes to acados through ``metacal export acados``
(:func:`metacal.mpc.export.write_acados`: the same dynamics, residuals, weights, LQR terminal
weight, thrust bounds and disturbance parameter, N and dt of ``MPCSettings()``), and
:mod:`metacal.bench.acados_driver`, run by PYTHON, builds one solver per variant of
:data:`VARIANTS` (SQP_RTI, Gauss-Newton, acados' ERK: RK4 without quaternion renormalization)
and runs its closed loop in its own process, reading and writing plain files.

Closed loop: the lemniscate, nominal plant (metacal's RK4 at the control period, quaternion
renormalized), ideal state feedback, ``d = 0``, the same cold start, and at every control step
what the metacal loop does: shift the previous solution by the control period, one RTI step,
apply the first input. Solvers, interleaved over ``rounds`` (the order rotated per round):
the acados variants; ``metacal-python`` (:class:`metacal.mpc.rti.MPC`, DAQP);
``metacal-compiled`` (:class:`metacal.clib.compiled_mpc.CompiledMPC`: the generated C step
in double, called from Python); ``metacal-c`` (the same C step through
:class:`metacal.clib.CFunction`). Each step is timed inside its process
(``time.perf_counter``; acados: setting the shifted guess,
the state and the parameters, the solve and reading the solution). Per solver: step time
median/p90/p99 (every step but each loop's first), the per-round ratio of its median to the
best acados variant's median of that round and their median, tracking RMSE m (position, over
axes and steps), failed steps. First-input agreement: on problems recorded along metacal's loop
(state, shifted linearization point, reference), the first input of one acados solve from
the same point against metacal's, for acados' ERK and for metacal's own discrete map
(``DISCRETE``), max |du| in N.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from metacal import MetacalError

VARIANTS = {
    "acados-pcond": ("PARTIAL_CONDENSING_HPIPM", "-", "ERK"),
    "acados-fcond": ("FULL_CONDENSING_HPIPM", "-", "ERK"),
    "acados-pcond5": ("PARTIAL_CONDENSING_HPIPM", "5", "ERK"),
    "acados-pcond-ctypes": ("PARTIAL_CONDENSING_HPIPM", "-", "ERK"),
}
"""acados solvers timed: name -> (qp_solver, cond_N (``-``: acados' default, N), integrator);
through acados' Cython interface (``AcadosOcpSolverCython``), the ``-ctypes`` one through its
default ctypes interface (``AcadosOcpSolver``)."""
CHECK_VARIANT = ("acados-discrete", ("PARTIAL_CONDENSING_HPIPM", "-", "DISCRETE"))
"""The variant with metacal's own discrete map, for the first-input agreement only."""
METACAL = ("metacal-python", "metacal-compiled", "metacal-c")
DRIVER = Path(__file__).with_name("acados_driver.py")
SKIP_LINE = ("acados comparison: skipped (no --acados PYTHON given; `make acados` creates "
             ".venv-acados/bin/python)")


def check_interpreter(python: str) -> str:
    """The path of ``python`` when it runs and imports acados; else a one-line error."""
    exe = shutil.which(python) or (python if os.path.isfile(python) else None)
    if exe is None:
        raise MetacalError(f"--acados: no interpreter {python!r}")
    res = subprocess.run([exe, "-c", "import acados, acados.acados_template"],
                         capture_output=True, text=True, timeout=120)
    if res.returncode != 0:
        last = (res.stderr.strip().splitlines() or ["failed"])[-1]
        raise MetacalError(f"--acados {python}: cannot import acados ({last}); `make acados` "
                           "creates .venv-acados")
    return exe


def _driver(python: str, *args: str, timeout: float = 1800) -> None:
    res = subprocess.run([python, str(DRIVER), *map(str, args)], capture_output=True, text=True,
                         timeout=timeout)
    if res.returncode != 0:
        last = (res.stderr.strip().splitlines() or ["failed"])[-1]
        raise MetacalError(f"acados driver {args[0]} failed: {last}")


def _case(params, settings, sc, control_dt: float, steps: int, case_dir: Path) -> dict:
    """The shared closed-loop case: cold start, references, shift, plant (files + arrays)."""
    from metacal.io import save_json
    from metacal.mpc.batch import BatchMPC
    from metacal.mpc.export import sx_graph
    from metacal.mpc.rti import MPC, shift_matrices
    from metacal.symbolic import quadrotor as quad

    refs_b = BatchMPC(params, settings, trajectory=sc.trajectory)
    hrefs = [refs_b.horizon_reference(k * control_dt, sc.trajectory)[0] for k in range(steps)]
    refs = np.array([h.stacked() for h in hrefs])
    x0 = np.array(sc.x0[0], dtype=float)
    cold = MPC(params, settings)
    cold.cold_start(x0, hrefs[0], np.zeros(3))
    Mx, Mu = shift_matrices(settings.horizon, control_dt / settings.dt)
    plant = quad.build_discrete_dynamics(params, control_dt)
    case_dir.mkdir(parents=True, exist_ok=True)
    for name, arr in (("x0", x0), ("X0", cold.X), ("U0", cold.U), ("refs", refs),
                      ("d", np.zeros(3))):
        np.save(case_dir / f"{name}.npy", arr, allow_pickle=False)
    save_json(case_dir / "shift.json", {"Mx": Mx.tolist(), "Mu": Mu.tolist()})
    save_json(case_dir / "plant.graph.json", sx_graph(plant))
    return {"hrefs": hrefs, "refs": refs, "x0": x0, "X0": cold.X.copy(), "U0": cold.U.copy(),
            "plant": plant}


def _rmse(xs: np.ndarray, refs: np.ndarray) -> float:
    e = xs[:len(refs), 0:3] - refs[:, 0, 0:3]
    return float(np.sqrt(np.mean(e**2)))


def _loop_python(params, settings, case, control_dt: float) -> dict:
    from metacal.mpc.rti import MPC
    from metacal.mpc.settings import STATUS_OK

    mpc = MPC(params, settings)
    mpc.warm_start(case["X0"], case["U0"])
    plant, x, d = case["plant"], case["x0"].copy(), np.zeros(3)
    times, xs, failed = [], [x], 0
    for k, ref in enumerate(case["hrefs"]):
        t0 = time.perf_counter()
        res = mpc.step(x, ref, d, elapsed=control_dt) if k else mpc.iterate(x, ref, d)
        times.append(time.perf_counter() - t0)
        failed += res.status != STATUS_OK
        x = np.array(plant(x, res.u, d)).ravel()
        xs.append(x)
    return {"times": times, "x": np.array(xs), "failed": failed}


def _loop_compiled(cmpc, case) -> dict:
    plant, x, d = case["plant"], case["x0"].copy(), np.zeros(3)
    cmpc.warm_start(case["X0"], case["U0"])
    times, xs, failed = [], [x], 0
    for ref in case["refs"]:
        t0 = time.perf_counter()
        u, status = cmpc.step(x, ref, d)
        times.append(time.perf_counter() - t0)
        failed += status != 0
        x = np.array(plant(x, u, d)).ravel()
        xs.append(x)
    return {"times": times, "x": np.array(xs), "failed": failed}


def _loop_cfunction(fn, case) -> dict:
    plant, x, d = case["plant"], case["x0"].copy(), np.zeros(3)
    X, U = case["X0"].T, case["U0"].T
    times, xs, failed = [], [x], 0
    for k, ref in enumerate(case["refs"]):
        t0 = time.perf_counter()
        status, (u0, Xn, Un) = fn(x, X, U, ref.T, d, float(k > 0))
        times.append(time.perf_counter() - t0)
        if status == 0:
            X, U = Xn, Un
        failed += status != 0
        x = np.array(plant(x, u0.ravel() if status == 0 else U[:, 0], d)).ravel()
        xs.append(x)
    return {"times": times, "x": np.array(xs), "failed": failed}


def _loop_acados(python, export_dir, build_dir, name, case_dir, tmp: Path) -> dict:
    out = tmp / f"{name}.npz"
    _driver(python, "run", export_dir, build_dir, name, case_dir, out)
    with np.load(out, allow_pickle=False) as r:
        return {"times": r["step_s"].tolist(), "solve": r["solve_s"].tolist(),
                "x": r["x"], "failed": int(np.sum(r["status"] != 0))}


def _agreement(python, params, settings, case, control_dt, export_dir, build_dir, tmp: Path,
               n_cases: int, cfn) -> dict:
    """First inputs of acados (ERK and metacal's discrete map) and of the C step against
    metacal's Python step on problems recorded along metacal's closed loop."""
    from metacal.mpc.rti import MPC

    mpc = MPC(params, settings)
    mpc.warm_start(case["X0"], case["U0"])
    plant, x, d = case["plant"], case["x0"].copy(), np.zeros(3)
    every = max(1, len(case["hrefs"]) // n_cases)
    rec = {k: [] for k in ("x", "X", "U", "REF", "d", "u0")}
    for k, ref in enumerate(case["hrefs"]):
        if k:
            mpc.shift(control_dt)
        if k % every == 0:
            for key, v in (("x", x), ("X", mpc.X), ("U", mpc.U), ("REF", ref.stacked()),
                           ("d", d)):
                rec[key].append(np.array(v, dtype=float))
        res = mpc.iterate(x, ref, d)
        if k % every == 0:
            rec["u0"].append(res.u.copy())
        x = np.array(plant(x, res.u, d)).ravel()
    arrs = {k: np.array(v) for k, v in rec.items()}
    cases = tmp / "cases.npz"
    np.savez(cases, **{k: v for k, v in arrs.items() if k != "u0"})
    out = {"problems": int(len(arrs["x"]))}
    for label, name in (("erk", "acados-pcond"), ("discrete", CHECK_VARIANT[0])):
        _driver(python, "check", export_dir, build_dir, name, cases, tmp / f"u0_{name}.npy")
        u_a = np.load(tmp / f"u0_{name}.npy", allow_pickle=False)
        out[f"acados_{label}_max_abs_du_N"] = float(np.max(np.abs(u_a - arrs["u0"])))
    u_c = [cfn(xi, Xi.T, Ui.T, Ri.T, di, 0.0)[1][0].ravel()
           for xi, Xi, Ui, Ri, di in zip(arrs["x"], arrs["X"], arrs["U"], arrs["REF"], arrs["d"])]
    out["c_step_max_abs_du_N"] = float(np.max(np.abs(np.array(u_c) - arrs["u0"])))
    return out


def compare(python: str, out: Path, rounds: int = 3, steps: int = 750,
            agreement_problems: int = 25) -> dict:
    """Run the comparison of the module docstring; returns the ``acados`` entry of
    ``results.json`` and prints the table. Files go to ``out/acados/``."""
    from metacal.clib import CFunction
    from metacal.clib.compiled_mpc import PREFIX, CompiledMPC
    from metacal.mpc.export import write_acados
    from metacal.mpc.settings import MPCSettings
    from metacal.sim import scenarios
    from metacal.sim.runner import RunConfig
    from metacal.symbolic.params import preset

    if rounds < 1 or steps < 2:
        raise MetacalError("--acados-rounds must be >= 1 and --acados-steps >= 2")
    python = check_interpreter(python)
    params, settings, control_dt = preset("paper"), MPCSettings(), RunConfig().dt
    sc = scenarios.build_scenario("lemniscate", params, "none")
    work = Path(out).resolve() / "acados"
    export_dir, build_dir, case_dir, tmp = (work / n for n in ("export", "build", "case", "tmp"))
    for p in (build_dir, tmp):
        shutil.rmtree(p, ignore_errors=True)
        p.mkdir(parents=True)
    write_acados(export_dir, params, settings)
    case = _case(params, settings, sc, control_dt, steps, case_dir)
    t0 = time.perf_counter()
    specs = [f"{n}:{':'.join(v)}" for n, v in [*VARIANTS.items(), CHECK_VARIANT]]
    _driver(python, "build", export_dir, build_dir, *specs)
    print(f"acados: {len(specs)} solvers built in {time.perf_counter() - t0:.0f} s", flush=True)
    cmpc = CompiledMPC(params, settings, control_dt)
    cfn = CFunction(cmpc.lib, f"{PREFIX}mpc_step")
    names = [*VARIANTS, *METACAL]
    runs = {n: [] for n in names}
    for r in range(rounds):
        order = names[r % len(names):] + names[:r % len(names)]
        for n in order:
            if n in VARIANTS:
                res = _loop_acados(python, export_dir, build_dir, n, case_dir, tmp)
            elif n == "metacal-python":
                res = _loop_python(params, settings, case, control_dt)
            elif n == "metacal-compiled":
                res = _loop_compiled(cmpc, case)
            else:
                res = _loop_cfunction(cfn, case)
            runs[n].append(res)
    agree = _agreement(python, params, settings, case, control_dt, export_dir, build_dir, tmp,
                       agreement_problems, cfn)
    return _summary(runs, case["refs"], rounds, steps, agree)


def _summary(runs: dict, refs: np.ndarray, rounds: int, steps: int, agree: dict) -> dict:
    med = {n: [float(np.median(np.asarray(r["times"][1:]) * 1e3)) for r in rs]
           for n, rs in runs.items()}
    best = [min(med[n][i] for n in VARIANTS) for i in range(rounds)]
    table = {}
    for n, rs in runs.items():
        ms = np.concatenate([np.asarray(r["times"][1:]) * 1e3 for r in rs])
        ratios = [m / b for m, b in zip(med[n], best)]
        table[n] = {"median_ms": float(np.median(ms)), "p90_ms": float(np.percentile(ms, 90)),
                    "p99_ms": float(np.percentile(ms, 99)), "round_medians_ms": med[n],
                    "round_ratios_to_best_acados": ratios,
                    "ratio_to_best_acados": float(np.median(ratios)),
                    "tracking_rmse": _rmse(rs[0]["x"], refs),
                    "failed": int(sum(r["failed"] for r in rs))}
        if "solve" in rs[0]:
            table[n]["solve_only_median_ms"] = float(np.median(np.concatenate(
                [np.asarray(r["solve"][1:]) * 1e3 for r in rs])))
    load = os.getloadavg()
    print(f"{'solver':18s} {'median':>8s} {'p90':>8s} {'p99':>8s} {'ratio':>6s} {'rmse m':>9s}")
    for n, t in table.items():
        print(f"{n:18s} {t['median_ms']:8.3f} {t['p90_ms']:8.3f} {t['p99_ms']:8.3f} "
              f"{t['ratio_to_best_acados']:6.2f} {t['tracking_rmse']:9.6f}")
    print(f"first input vs metacal-python on {agree['problems']} problems: acados ERK "
          f"{agree['acados_erk_max_abs_du_N']:.2e} N, acados with metacal's map "
          f"{agree['acados_discrete_max_abs_du_N']:.2e} N, C step "
          f"{agree['c_step_max_abs_du_N']:.2e} N; load {load[0]:.2f}")
    return {"solvers": table, "first_input_agreement": agree,
            "ratio_definition": "median over rounds of (solver's median step) / (the smallest "
                                "acados variant median of that round)",
            "variants": {n: dict(zip(("qp_solver", "cond_N", "integrator"), v))
                         for n, v in VARIANTS.items()},
            "rounds": rounds, "steps": steps, "loadavg_at_end": list(load),
            "targets": {"metacal-compiled": 1.0, "metacal-c": 0.5},
            "python": sys.version.split()[0]}


def run(python: str | None, out: Path, rounds: int = 3, steps: int = 750) -> dict:
    """The ``acados`` entry of ``results.json``: :func:`compare` with ``python``, or a skip
    record (and one printed line) without it."""
    if not python:
        print(SKIP_LINE)
        return {"skipped": SKIP_LINE}
    return compare(python, out, rounds, steps)
