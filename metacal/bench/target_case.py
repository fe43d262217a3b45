"""The recorded closed loop of ``metacal bench target`` (:mod:`metacal.bench.target`): the
host chain with the double library and the ``bench_case.h`` the image is built with.

The chain per control step is the one of ``firmware/main.c``: checked estimator step, MPC
step, DFBC outer and inner loop. The MPC's first input flies metacal's nominal plant at the
control period with the constant external acceleration :data:`D_TRUE`; the estimator sees the
exact state and the body specific force.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from metacal import MetacalError

D_TRUE = (0.8, -0.5, 0.3)
"""External acceleration (m/s^2, world) of the recording plant."""
ENTRY_POINTS = ("step_checked", "step", "mpc_step", "dfbc_outer", "dfbc_inner")
"""The library's entry points the image times (without the prefix)."""


def _literal(a: np.ndarray) -> str:
    return ", ".join(f"{float(np.float32(v))!r}f" for v in np.asarray(a).ravel())


def record(params, settings, steps: int, lib_double: Path, prefix: str) -> dict:
    """The host closed loop with the double library (module docstring): per step the inputs
    ``y`` (16), ``u_prev`` (4), ``x`` (13), ``ref`` ((N+1) * 14), the outputs ``out`` in the
    order of :data:`metacal.bench.target.OUTPUTS` and the return codes ``status``; the cold
    start ``X0``, ``U0`` and the DFBC's first ``thrust0``."""
    from metacal.clib import CFunction
    from metacal.mpc.batch import BatchMPC
    from metacal.mpc.rti import MPC
    from metacal.sim import scenarios
    from metacal.sim.runner import RunConfig
    from metacal.symbolic import quadrotor as quad
    from metacal.symbolic import rotations as rot

    fn = {n: CFunction(lib_double, f"{prefix}{n}") for n in ENTRY_POINTS}
    cfg_src = (lib_double.parent / "metacal_config.h").read_text()
    state0 = _c_array(cfg_src, f"{prefix}state0")
    pvec = _c_array(cfg_src, f"{prefix}params")
    dt = RunConfig().dt
    sc = scenarios.build_scenario("lemniscate", params, "none")
    refs_b = BatchMPC(params, settings, trajectory=sc.trajectory)
    plant = quad.build_discrete_dynamics(params, dt)
    f = quad.build_dynamics(params)
    d_true = np.asarray(D_TRUE)
    x = np.array(sc.x0[0], dtype=float)
    ref0 = refs_b.horizon_reference(0.0, sc.trajectory)[0]
    cold = MPC(params, settings)
    cold.cold_start(x, ref0, np.zeros(3))
    X0, U0 = cold.X.T.copy(), cold.U.T.copy()               # (13, N+1), (4, N)
    X, U = X0, U0
    state, u_prev = state0.copy(), np.full(4, params.hover_thrust)
    thrust, R_des, omega_ff, ctrl = params.mass * 9.81, np.eye(3), np.zeros(3), np.zeros(6)
    rec = {k: [] for k in ("y", "u_prev", "x", "ref", "out", "status")}
    for k in range(steps):
        ref = refs_b.horizon_reference(k * dt, sc.trajectory)[0].stacked()   # (N+1, 14)
        acc = np.array(f(x, u_prev, d_true)).ravel()[3:6]
        R = np.array(rot.rotation_matrix_from_quaternion_wxyz(x[6:10]))
        y = np.concatenate([x[0:13], R.T @ (acc - quad.GRAVITY_W)])
        s_est, (state_n, d_hat) = fn["step_checked"](state, y, u_prev, pvec, 1.0)
        state = state_n.ravel()
        d_hat = d_hat.ravel()
        s_mpc, (u0, Xn, Un) = fn["mpc_step"](x, X, U, ref.T, d_hat, float(k > 0))
        if s_mpc == 0:
            X, U, u0 = Xn, Un, u0.ravel()
        else:
            u0 = U[:, 0].copy()
        r0 = ref[0]
        s_o, (th, Rn, om, ok_o) = fn["dfbc_outer"](x, r0[0:3], r0[3:6], r0[6:9], r0[9:12],
                                                  r0[12], r0[13], d_hat, thrust, R_des, omega_ff)
        thrust, R_des, omega_ff = float(th.ravel()[0]), Rn, om.ravel()
        s_i, (u, ctrl_n, sat, ok_i) = fn["dfbc_inner"](x, thrust, R_des, omega_ff, ctrl, u_prev)
        ctrl = ctrl_n.ravel()
        for key, v in (("y", y), ("u_prev", u_prev), ("x", x), ("ref", ref)):
            rec[key].append(np.array(v, dtype=float).ravel())
        rec["out"].append(np.concatenate([d_hat, u0, [thrust], R_des.ravel(order="F"),
                                          omega_ff, ok_o.ravel(), u.ravel(), sat.ravel(),
                                          ok_i.ravel()]))
        rec["status"].append([s_est | (4 * bool(s_o)) | (8 * bool(s_i)), s_mpc])
        x = np.array(plant(x, u0, d_true)).ravel()
        u_prev = u0
    out = {k: np.array(v) for k, v in rec.items()}
    out.update(X0=X0, U0=U0, thrust0=params.mass * 9.81)
    return out


def _c_array(src: str, name: str) -> np.ndarray:
    m = re.search(rf"{re.escape(name)}\[[^\]]*\]\s*=\s*\{{([^}}]*)\}}", src)
    if m is None:
        raise MetacalError(f"{name} not found in metacal_config.h")
    return np.array([float(v.rstrip("f")) for v in m.group(1).split(",")])


def case_header(rec: dict, prefix: str, sizes: dict, n_state: int) -> str:
    """``bench_case.h``: the recorded inputs as ``casadi_real`` arrays (float literals) and
    the sizes the image's static buffers need."""
    steps, nodes = rec["x"].shape[0], rec["ref"].shape[1] // 14
    rows = []
    for name, n in (("y", 16), ("u_prev", 4), ("x", 13), ("ref", 14 * nodes)):
        body = ",\n".join("  {" + _literal(r) + "}" for r in rec[name])
        rows.append(f"static const casadi_real bench_{name}[{steps}][{n}] = {{\n{body}\n}};")
    return "\n".join([
        "/* Recorded inputs of metacal's target bench (written by metacal.bench.target). */",
        "#ifndef BENCH_CASE_H", "#define BENCH_CASE_H",
        f"#define BENCH_PFX(name) {prefix}##name", f"#define BENCH_STEPS {steps}",
        f"#define BENCH_NODES {nodes}", f"#define BENCH_N_STATE {n_state}",
        *(f"#define BENCH_{k} {v}" for k, v in sizes.items()),
        f"#define BENCH_THRUST0 {float(rec['thrust0'])!r}f",
        f"static const casadi_real bench_X0[{rec['X0'].size}] = {{"
        f"{_literal(rec['X0'].ravel(order='F'))}}};",
        f"static const casadi_real bench_U0[{rec['U0'].size}] = {{"
        f"{_literal(rec['U0'].ravel(order='F'))}}};",
        *rows, "#endif", ""])


def work_sizes(lib_double: Path, prefix: str) -> dict:
    """The largest ``arg``/``res``/``iw``/``w`` sizes over the entry points of the library."""
    import ctypes

    lib = ctypes.CDLL(str(lib_double))
    tot = {"ARG": 1, "RES": 1, "IW": 1, "W": 1}
    for n in ENTRY_POINTS:
        v = [ctypes.c_longlong() for _ in range(4)]
        getattr(lib, f"{prefix}{n}_work")(*[ctypes.byref(a) for a in v])
        for key, a in zip(("ARG", "RES", "IW", "W"), v):
            tot[key] = max(tot[key], int(a.value))
    tot["ARG"], tot["RES"] = max(tot["ARG"], 11), max(tot["RES"], 4)
    return tot
