"""Disturbance prediction along the MPC horizon against a constant estimate.

The MPC can take the disturbance as a model ``d_k = disturbance_model(x_k, theta)`` evaluated
at every predicted state (the ``disturbance_model`` option of :class:`metacal.mpc.rti.MPC`;
``d_hat`` is then ``theta``) instead of one ``d_hat`` held over the horizon. This matters
when the disturbance depends on the state the vehicle is about to reach, e.g. aerodynamic drag
on a fast trajectory.

Setup: the paper's lemniscate (up to ~5 m/s), nominal model without drag, true plant with
the drag of the paper's mismatch ``D = diag(0.6, 0.6, 0.1)`` 1/s, i.e. the disturbance
``d(x) = -R D R^T v`` (m/s^2, world; ``R`` body->world, ``v`` world velocity). Two MPCs get
the same knowledge, so the comparison isolates the prediction:

1. constant: ``d_hat = d(x_now)``, the true disturbance at the current state, held;
2. predicted: ``disturbance_model(x, theta) = -R diag(theta) R^T v`` with ``theta = D``,
   evaluated along the predicted states.

The loop runs the true plant (RK4 at 50 Hz, thrusts held) and prints the position RMSE of
each; a tracking plot per MPC goes to ``--out``.

Run: ``python examples/mpc_disturbance_prediction.py [--out DIR] [--smoke]``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import casadi as ca
import numpy as np

from metacal.mpc.batch import BatchMPC
from metacal.mpc.rti import MPC
from metacal.mpc.settings import STATUS_OK, MPCSettings
from metacal.sim import metrics
from metacal.sim import trajectories as trj
from metacal.sim.plots import plot_tracking
from metacal.sim.scenarios import initial_states
from metacal.symbolic import quadrotor as quad
from metacal.symbolic import rotations as rot
from metacal.symbolic.params import preset

DRAG = np.array([0.6, 0.6, 0.1])   # 1/s, true drag the nominal model lacks
DT = 0.02                          # s, control period


def drag_model() -> ca.Function:
    """``d(x (13), theta (3)) = -R diag(theta) R^T v`` (m/s^2, world)."""
    x, theta = ca.SX.sym("x", quad.NX), ca.SX.sym("theta", 3)
    R = rot.rotation_matrix_from_quaternion_wxyz(x[quad.STATE.q])
    d = -ca.mtimes(R, theta * ca.mtimes(R.T, x[quad.STATE.v]))
    return ca.Function("drag_model", [x, theta], [d])


def fly(predicted: bool, duration: float) -> dict:
    """One closed loop; returns tracking RMSE (m) and the trajectories."""
    params = preset("paper")
    settings = MPCSettings(qp_solver="osqp")
    dm = drag_model()
    mpc = MPC(params, settings, disturbance_model=dm if predicted else None)
    traj = trj.lemniscate()
    refs = BatchMPC(params, settings, trajectory=traj)
    plant = quad.build_plant_step(params, DT)
    x = initial_states(traj)[0]
    xs, ps = [], []
    for k in range(int(round(duration / DT))):
        ref = refs.horizon_reference(k * DT, traj)[0]
        arg = DRAG if predicted else np.array(dm(x, DRAG)).ravel()
        r = mpc.step(x, ref, arg, elapsed=DT)
        if r.status != STATUS_OK:
            raise RuntimeError(f"MPC step {k} failed: {r.qp_status}")
        xs.append(x[0:3].copy())
        ps.append(ref.p[0])
        x = np.array(plant(x, r.u, np.zeros(3), params.mass, params.inertia, DRAG)[0]).ravel()
    xs, ps = np.array(xs), np.array(ps)
    return {"tracking_rmse": float(metrics.rmse(xs - ps)), "p": xs, "p_ref": ps}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results/example_mpc_prediction"))
    ap.add_argument("--smoke", action="store_true", help="short run for the test suite")
    args = ap.parse_args(argv)
    duration = 2.0 if args.smoke else 7.5
    results = {}
    for name, predicted in (("constant", False), ("predicted", True)):
        r = fly(predicted, duration)
        results[name] = r["tracking_rmse"]
        print(f"{name:9s} d over the horizon: tracking RMSE {r['tracking_rmse']:.4f} m")
        t = np.arange(len(r["p"])) * DT
        plot_tracking(t, r["p"], r["p_ref"], args.out / f"{name}.png",
                      f"MPC, drag mismatch, {name} disturbance")
    return results


if __name__ == "__main__":
    main()
