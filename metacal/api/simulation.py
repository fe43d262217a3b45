"""One closed-loop flight of a named scenario, as ``metacal simulate`` flies it."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from metacal.api import vehicles
from metacal.sim.runner import RunLog
from metacal.symbolic.gains import Gains
from metacal.symbolic.params import QuadParams


def feeds_forward(estimator: str, feedforward: bool | None) -> bool:
    """Whether a flight feeds the estimate forward: as asked, else (None) whenever an
    estimator (not ``none``) is chosen."""
    return estimator != "none" if feedforward is None else bool(feedforward)


def simulate(scenario: str = "lemniscate", estimator: str = "none", *,
             vehicle: str | Path | QuadParams = "paper", mismatch: str = "paper",
             track: str = "imu", controller: str = "dfbc", feedforward: bool | None = None,
             seed: int = 0, duration: float | None = None,
             gains: Gains | str | Path | None = None,
             model_dir: str | Path | None = None) -> RunLog:
    """One closed-loop flight of a named scenario (``hover``, ``circle``, ``lemniscate``)
    with the CasADi plant, as ``metacal simulate`` runs it.

    The true plant differs from ``vehicle`` by ``mismatch`` (``"paper"`` or ``"none"``);
    ``track`` is the measurement track (``imu``, ``velocity``, ``ideal``); ``controller`` is
    ``"dfbc"`` or ``"mpc"``; ``feedforward`` feeds ``d_hat`` to it (default: whenever an
    estimator is chosen, :func:`feeds_forward`).
    Returns the :class:`~metacal.sim.runner.RunLog` of the one rollout: arrays (1, T, ...)
    under flight-log names (``p``, ``v``, ``q``, ``omega``, ``accel``, ``d_hat``, ``d_true``,
    ``p_ref``, ...), times ``log.t`` (T,) s.
    """
    from metacal.sim import scenarios
    from metacal.sim.runner import RunConfig, run_closed_loop
    from metacal.sim.sensors import SensorConfig, Sensors
    from metacal.symbolic.estimators import build_estimator

    params = vehicles.vehicle(vehicle)
    sc = scenarios.build_scenario(scenario, params, mismatch)
    cfg = RunConfig(duration=duration or sc.duration,
                    feedforward=feeds_forward(estimator, feedforward))
    est = build_estimator(estimator, params, track, vehicles.gains(gains),
                          None if model_dir is None else Path(model_dir))
    ctrl = vehicles.controller(controller, params, cfg, sc.trajectory)
    return run_closed_loop(params, sc.trajectory, ctrl, est, x0=sc.x0, config=cfg,
                           mismatch=sc.mismatch, force=sc.force,
                           sensors=Sensors(SensorConfig(track=track)), seeds=np.array([seed]))
