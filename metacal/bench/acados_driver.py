"""The acados side of ``metacal bench mpc --acados PYTHON``: a script run by PYTHON (the
interpreter that has ``acados_template``), never imported by metacal.

It imports only numpy and the loader ``acados_model.py`` of a ``metacal export acados``
directory (which brings the acados CasADi), and talks to metacal through plain files
(``.npy`` arrays, JSON):

- ``build EXPORT BUILD VARIANT...``: generate and compile one acados solver per variant
  (``NAME:QP_SOLVER:COND_N:INTEGRATOR``, ``COND_N`` ``-`` for acados' default) into
  ``BUILD/NAME``;
- ``run EXPORT BUILD NAME CASE OUT``: one closed loop with that solver on the case directory
  ``CASE`` (``x0.npy`` (13), ``X0.npy`` (N+1, 13), ``U0.npy`` (N, 4) the cold start,
  ``refs.npy`` (steps, N+1, 14), ``d.npy`` (n_p), ``shift.json`` with the interpolation
  matrices of the control period and the plant graph ``plant.graph.json``). Per control step
  it does what metacal's loop does: shift the previous solution (linear interpolation between
  nodes, quaternions renormalized), set the measured state and the per-stage parameters,
  one SQP_RTI solve, read the solution; the plant then advances the state. Writes ``OUT``
  (``.npz``: ``step_s``, ``solve_s`` (solve alone), ``x`` (steps+1, 13), ``u``, ``status``);
- ``check EXPORT BUILD NAME CASES OUT``: one solve per recorded problem (``CASES``: ``.npz``
  with ``x``, ``X``, ``U``, ``REF``, ``d`` stacked over problems), from that linearization
  point; writes the first inputs ``u0`` (.npy).

Timing: ``time.perf_counter`` around each step inside this process.
"""

import ctypes
import importlib.util
import json
import os
import sys
import time
from pathlib import Path

if sys.path and Path(sys.path[0]).resolve() == Path(__file__).resolve().parent:
    sys.path.pop(0)       # this script's folder is metacal's, not a package root

import numpy as np  # noqa: E402


def _env():
    import acados

    here = str(Path(acados.__file__).resolve().parent)   # acados_template lives inside
    if here not in sys.path:
        sys.path.insert(0, here)
    os.environ.setdefault("ACADOS_SOURCE_DIR", acados.DIR)
    os.environ.setdefault("TERA_PATH", acados.TERA_PATH)
    os.environ.setdefault("ACADOS_PYTHON_INTERFACE_PATH", acados.TEMPLATE_DIR)
    # the generated Makefile runs `cython` (this interpreter's) on the .pyx it expects at
    # ACADOS_SOURCE_DIR/interfaces/acados_template/acados_template (`make acados` links it)
    os.environ["PATH"] = os.path.dirname(sys.executable) + os.pathsep + os.environ["PATH"]
    for lib in ("libblasfeo.so", "libhpipm.so", "libqpOASES_e.so", "libacados.so"):
        path = Path(acados.LIB_DIR) / lib
        if path.exists():
            ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)


def _loader(export_dir):
    spec = importlib.util.spec_from_file_location("acados_model",
                                                  Path(export_dir) / "acados_model.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _solver(export_dir, build_dir, name, qp_solver, cond_n, integrator, build):
    """Generate and compile (``build``) or load the solver ``name``: acados' Cython
    interface (``AcadosOcpSolverCython``, its fastest from Python) for names without the
    suffix ``-ctypes``, else the default ctypes one (``AcadosOcpSolver``)."""
    from acados_template import AcadosOcpSolver

    am = _loader(export_dir)
    out = (Path(build_dir) / name).resolve()
    out.mkdir(parents=True, exist_ok=True)
    ident = name.replace("-", "_")
    o = am.ocp(qp_solver=qp_solver, cond_N=None if cond_n in ("-", None) else int(cond_n),
               integrator=integrator, name="mc_" + ident)
    o.code_export_directory = str(out / f"code_{ident}")
    json_file = str(out / "acados_ocp.json")
    cython = not name.endswith("-ctypes")
    if cython and not _cython_ready():
        raise SystemExit("acados' Cython interface is not buildable here (needs `cython` in "
                         "this interpreter and the link made by `make acados`)")
    os.chdir(out)                      # the Cython module is imported relative to here
    if str(out) not in sys.path:
        sys.path.insert(0, str(out))
    if build:
        AcadosOcpSolver.generate(o, json_file=json_file)
        AcadosOcpSolver.build(o.code_export_directory, with_cython=cython, verbose=False)
        (out / "variant.json").write_text(json.dumps(
            {"qp_solver": qp_solver, "cond_N": cond_n, "integrator": integrator}))
        return None
    if cython:
        return AcadosOcpSolver.create_cython_solver(json_file)
    return AcadosOcpSolver(o, json_file=json_file, build=False, generate=False, verbose=False)


def _cython_ready():
    import acados

    pyx = (Path(acados.DIR) / "interfaces" / "acados_template" / "acados_template"
           / "acados_ocp_solver_pyx.pyx")
    return pyx.exists() and (Path(sys.executable).parent / "cython").exists()


def _load_variant(export_dir, build_dir, name):
    v = json.loads((Path(build_dir) / name / "variant.json").read_text())
    return _solver(export_dir, build_dir, name, v["qp_solver"], v["cond_N"], v["integrator"],
                   build=False)


def _normalized(X):
    q = X[:, 6:10]
    X[:, 6:10] = q / np.sqrt(np.einsum("ij,ij->i", q, q))[:, None]
    return X


def run(export_dir, build_dir, name, case_dir, out):
    case = Path(case_dir)
    solver = _load_variant(export_dir, build_dir, name)
    am = _loader(export_dir)
    plant = am.load_graph(case / "plant.graph.json")
    N = am.problem()["N"]
    refs = np.load(case / "refs.npy", allow_pickle=False)
    d = np.load(case / "d.npy", allow_pickle=False)
    shift = json.loads((case / "shift.json").read_text())
    Mx, Mu = np.asarray(shift["Mx"]), np.asarray(shift["Mu"])
    X = np.load(case / "X0.npy", allow_pickle=False)
    U = np.load(case / "U0.npy", allow_pickle=False)
    x = np.load(case / "x0.npy", allow_pickle=False)
    steps = refs.shape[0]
    step_s, solve_s, status = np.zeros(steps), np.zeros(steps), np.zeros(steps, dtype=int)
    xs, us = [x.copy()], []
    for k in range(steps):
        t0 = time.perf_counter()
        if k > 0:                                      # shift the previous solution
            X, U = _normalized(Mx @ X), Mu @ U
        ref = refs[k]
        for j in range(N):
            solver.set(j, "x", X[j])
            solver.set(j, "u", U[j])
            solver.set(j, "p", np.concatenate([d, ref[j]]))
        solver.set(N, "x", X[N])
        solver.set(N, "p", np.concatenate([d, ref[N]]))
        solver.set(0, "lbx", x)
        solver.set(0, "ubx", x)
        t1 = time.perf_counter()
        st = solver.solve()
        t2 = time.perf_counter()
        X = np.array([solver.get(j, "x") for j in range(N + 1)])
        U = np.array([solver.get(j, "u") for j in range(N)])
        u0 = U[0].copy()
        step_s[k], solve_s[k], status[k] = time.perf_counter() - t0, t2 - t1, st
        x = np.array(plant(x, u0, d)).ravel()
        xs.append(x.copy())
        us.append(u0)
    np.savez(out, step_s=step_s, solve_s=solve_s, x=np.array(xs), u=np.array(us),
             status=status)


def check(export_dir, build_dir, name, cases, out):
    solver = _load_variant(export_dir, build_dir, name)
    c = np.load(cases, allow_pickle=False)
    N = _loader(export_dir).problem()["N"]
    u0 = []
    for i in range(c["x"].shape[0]):
        X, U, ref, d = c["X"][i], c["U"][i], c["REF"][i], c["d"][i]
        for j in range(N):
            solver.set(j, "x", X[j])
            solver.set(j, "u", U[j])
            solver.set(j, "p", np.concatenate([d, ref[j]]))
        solver.set(N, "x", X[N])
        solver.set(N, "p", np.concatenate([d, ref[N]]))
        solver.set(0, "lbx", c["x"][i])
        solver.set(0, "ubx", c["x"][i])
        solver.solve()
        u0.append(solver.get(0, "u"))
    np.save(out, np.array(u0), allow_pickle=False)


def main(argv):
    _env()
    cmd = argv[0]
    export_dir, build_dir = (str(Path(a).resolve()) for a in argv[1:3])
    argv = [cmd, export_dir, build_dir,
            *(str(Path(a).resolve()) if cmd != "build" and i != 0 else a
              for i, a in enumerate(argv[3:]))]
    if cmd == "build":
        for spec in argv[3:]:
            name, qp_solver, cond_n, integrator = spec.split(":")
            _solver(export_dir, build_dir, name, qp_solver, cond_n, integrator, build=True)
    elif cmd == "run":
        run(export_dir, build_dir, *argv[3:6])
    elif cmd == "check":
        check(export_dir, build_dir, *argv[3:6])
    else:
        raise SystemExit(f"unknown command {cmd!r}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
