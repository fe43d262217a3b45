"""MPC on an aggressive circle: thrust limits active, and the fallback chain at work.

A 2 m circle flown in 2.2 s needs about 16 m/s^2 of centripetal acceleration: with gravity
the collective thrust asks for more than the four rotors' ``thrust_max`` (6 N each on the
``paper`` vehicle) during the first turn, so the rotor bounds of the MPC are active. The MPC
respects them by construction (hard box constraints of every QP) where the DFBC saturates
after the fact.

A failed QP solve is answered by the chain of :mod:`metacal.mpc.rti`: the shifted previous
solution for at most ``max_shifted`` (5) steps, then the fallback controller (the DFBC, kept
current as a hot standby), until a solve succeeds again. To see it, the script cuts the QP
solver's iteration budget to one iteration (every solve fails) during an "outage" of 0.3 s in
the middle of the turn, and counts the steps per status (ok / shifted / fallback). Printed per
loop: position RMSE, fraction of steps with a rotor at a limit, the step counts.

Run: ``python examples/mpc_thrust_limits.py [--out DIR] [--smoke]``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from metacal.mpc.batch import BatchMPC
from metacal.mpc.dfbc import DFBC
from metacal.mpc.settings import STATUS_NAMES, MPCSettings
from metacal.sim import metrics
from metacal.sim import trajectories as tr
from metacal.sim.plots import plot_tracking
from metacal.sim.runner import RunConfig, run_closed_loop
from metacal.sim.scenarios import initial_states
from metacal.symbolic.params import preset


class StatusCountingMPC(BatchMPC):
    """:class:`BatchMPC` (OSQP) that counts the status of every step of rollout 0 and lets
    every QP solve fail during ``outage`` (start, end) s."""

    def __init__(self, *args, outage: tuple[float, float] | None = None, **kwargs):
        self.outage = outage
        super().__init__(*args, **kwargs)

    def reset(self, batch: int) -> None:
        super().reset(batch)
        self.counts = dict.fromkeys(STATUS_NAMES.values(), 0)
        self.timeline = []

    def outer(self, t, x, ref, d_hat):
        t_now = float(np.max(t))
        down = self.outage is not None and self.outage[0] <= t_now < self.outage[1]
        for m in self._instances:
            if m.qp._solver is not None:
                m.qp._solver.update_settings(max_iter=1 if down else self.settings.qp_max_iter)
        cmd = super().outer(t, x, ref, d_hat)
        status = STATUS_NAMES[int(self.status[0])]
        self.counts[status] += 1
        self.timeline.append(status)
        return cmd


def fly(settings: MPCSettings | None, duration: float,
        outage: tuple[float, float] | None = None) -> dict:
    """One closed loop on the aggressive circle (nominal plant): MPC with ``settings`` (OSQP)
    and the DFBC fallback, or the DFBC alone when ``settings`` is None."""
    params = preset("paper")
    traj = tr.circle(radius=2.0, period=1.6, altitude=1.0)
    cfg = RunConfig(duration=duration)
    dfbc = DFBC(params, cfg.dt_inner)
    ctrl = dfbc if settings is None else StatusCountingMPC(
        params, settings, trajectory=traj, fallback=dfbc, outage=outage)
    log = run_closed_loop(params, traj, ctrl, x0=initial_states(traj), config=cfg)
    fl = log.flight_log(0)
    err = fl["x_true"][:, 0:3] - fl["p_ref"]
    out = {"tracking_rmse": float(metrics.rmse(err)),
           "saturated_fraction": float(np.mean(fl["saturated"])), "flight_log": fl}
    if settings is not None:
        out["status_counts"] = ctrl.counts
        out["timeline"] = ctrl.timeline
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results/example_mpc_thrust_limits"))
    ap.add_argument("--smoke", action="store_true", help="short run for the test suite")
    args = ap.parse_args(argv)
    duration = 1.2 if args.smoke else 4.4
    outage = (0.5, 0.8) if args.smoke else (1.0, 1.3)
    mpc = MPCSettings(qp_solver="osqp")
    cases = {"dfbc": (None, None), "mpc": (mpc, None), "mpc_with_outage": (mpc, outage)}
    results = {}
    for name, (settings, out) in cases.items():
        r = fly(settings, duration, out)
        fl = r.pop("flight_log")
        results[name] = r
        counts = r.get("status_counts", {})
        print(f"{name:20s} RMSE {r['tracking_rmse']:.3f} m, rotor at a limit "
              f"{100 * r['saturated_fraction']:.0f}% of steps"
              + (f", steps {counts}" if counts else ""))
        plot_tracking(fl["t"], fl["x_true"][:, 0:3], fl["p_ref"], args.out / f"{name}.png",
                      f"{name}, circle r = 2 m, T = 2.2 s")
    return results


if __name__ == "__main__":
    main()
