"""Closed-loop flights of named scenarios, as ``metacal simulate`` flies them: :func:`fly`
(the flight with everything that flew it) and :func:`simulate` (its log)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from metacal import MetacalError
from metacal.api import vehicles
from metacal.sim.runner import RunConfig, RunLog
from metacal.symbolic.gains import Gains
from metacal.symbolic.params import QuadParams

if TYPE_CHECKING:
    from metacal.sim.sensors import SensorConfig
    from metacal.symbolic.estimators import Estimator


def feeds_forward(estimator: str, feedforward: bool | None) -> bool:
    """Whether a flight feeds the estimate forward: as asked, else (None) whenever an
    estimator (not ``none``) is chosen."""
    return estimator != "none" if feedforward is None else bool(feedforward)


def check_duration(cfg: RunConfig) -> None:
    """Refuse runs shorter than two loop periods (no metric is defined) or whose log would
    not fit in memory (:func:`metacal.sim.runner.log_bytes` against
    :func:`metacal.io.check_allocation`)."""
    from metacal.io import check_allocation
    from metacal.sim.runner import log_bytes

    if cfg.n_steps < 2:
        raise MetacalError(f"--duration {cfg.duration:g} s is shorter than two loop periods "
                           f"({2 * cfg.dt:g} s)")
    check_allocation(log_bytes(1, cfg.n_steps), f"--duration {cfg.duration:g} s: the "
                     f"simulation log")


@dataclass
class Flight:
    """One closed-loop flight (:func:`fly`): its log, the vehicle, estimator and controller
    flown, the loop timing, the sensor settings, the wall time of the run, s, and where the
    estimator's gains came from (:func:`metacal.api.vehicles.estimator_gains`)."""

    log: RunLog
    params: QuadParams
    estimator: Estimator
    controller: object
    config: RunConfig
    sensors: SensorConfig
    wall_time_s: float
    gains_source: str = "defaults"

    def metrics(self) -> dict:
        """Tracking (and, with an estimator, estimation) figures of the flight
        (:mod:`metacal.sim.metrics`, whole run): RMSE, per axis, paper metric, saturation,
        the samples the estimator rejected."""
        from metacal.sim import metrics

        fl = self.log.flight_log(0)
        e = fl["x_true"][:, 0:3] - fl["p_ref"]
        out = {"tracking_rmse": float(metrics.rmse(e)),
               "tracking_rmse_axes": metrics.rmse_axes(e),
               "tracking_rmse_paper": float(metrics.paper_metric(e, metrics.PAPER_N_TRACKING)),
               "saturation_fraction": float(np.mean(fl["saturated"])),
               "wall_time_s": self.wall_time_s}
        if hasattr(self.controller, "rejected"):
            out["controller_rejected_steps"] = int(self.controller.rejected[0])
        est = self.estimator
        if est.name != "none":
            out["estimator_samples_rejected"] = {"missing": int(est.missing[0]),
                                                 "invalid": int(est.invalid[0]),
                                                 "gated": int(est.gated[0])}
            e_est = fl["d_hat"] - fl["d_true"]
            out["estimation_rmse"] = float(metrics.rmse(e_est))
            out["estimation_rmse_paper"] = float(
                metrics.paper_metric(e_est, metrics.PAPER_N_ESTIMATION))
        return out


def fly(scenario: str = "lemniscate", estimator: str = "none", *,
        vehicle: str | Path | QuadParams = "paper", mismatch: str = "paper",
        track: str = "imu", controller: str = "dfbc", plant: str = "casadi",
        feedforward: bool | None = None, seed: int = 0, duration: float | None = None,
        gains: Gains | str | Path | None = None, model_dir: str | Path | None = None,
        drag_model: str | Path | None = None, imu: dict | None = None) -> Flight:
    """One closed-loop flight of a named scenario: ``hover``, ``circle``, ``lemniscate``
    (true plant: ``vehicle`` with ``mismatch``) or a MuJoCo scene (``payload``, ``wind``,
    ``push``); ``plant`` ``casadi`` (the batch plant) or ``mujoco``; ``track`` the measurement
    track (``imu``, ``velocity``, ``ideal``) with the IMU realism settings ``imu``
    (:data:`metacal.sim.sensors.IMU_REALISM`); ``controller`` ``dfbc`` or ``mpc``;
    ``feedforward`` feeds ``d_hat`` to it (default: whenever an estimator is chosen,
    :func:`feeds_forward`); ``gains``: a gains TOML or :class:`Gains` made for the loop period
    (default: the gains the model carries for the estimator and track, else the built-in
    gains; :func:`metacal.api.vehicles.estimator_gains`); ``model_dir`` / ``drag_model``:
    the learned artifacts (default: the shipped models)."""
    from metacal.sim import scenarios
    from metacal.sim.mujoco_scenarios import SCENE_SCENARIOS, build_scene_scenario
    from metacal.sim.runner import run_closed_loop
    from metacal.sim.sensors import SensorConfig, Sensors
    from metacal.symbolic.estimators import build_estimator

    params = vehicles.vehicle(vehicle)
    if scenario in SCENE_SCENARIOS:
        sc, true_plant = build_scene_scenario(scenario, params, plant, [seed])
    else:
        sc, true_plant = scenarios.build_scenario(scenario, params, mismatch), None
    cfg = RunConfig(duration=duration or sc.duration,
                    feedforward=feeds_forward(estimator, feedforward))
    check_duration(cfg)
    sensor_cfg = SensorConfig(track=track, **(imu or {}))
    ctrl = vehicles.controller(controller, params, cfg, sc.trajectory)
    g, source = vehicles.certified_gains(estimator, track, gains, model_dir)
    est = build_estimator(estimator, params, track, g, model_dir, drag_model, period=cfg.dt)
    if plant == "mujoco" and true_plant is None:
        from metacal.sim.mujoco_plant import MujocoPlant  # the only module that imports mujoco

        true_plant = MujocoPlant(params, cfg.dt_inner)
    t0 = time.perf_counter()
    log = run_closed_loop(params, sc.trajectory, ctrl, est, x0=sc.x0, config=cfg,
                          mismatch=sc.mismatch, force=sc.force, sensors=Sensors(sensor_cfg),
                          seeds=np.array([seed]), plant=true_plant)
    return Flight(log, params, est, ctrl, cfg, sensor_cfg, time.perf_counter() - t0, source)


def simulate(scenario: str = "lemniscate", estimator: str = "none", *,
             vehicle: str | Path | QuadParams = "paper", mismatch: str = "paper",
             track: str = "imu", controller: str = "dfbc", feedforward: bool | None = None,
             seed: int = 0, duration: float | None = None,
             gains: Gains | str | Path | None = None,
             model_dir: str | Path | None = None) -> RunLog:
    """One closed-loop flight of a named scenario (``hover``, ``circle``, ``lemniscate``)
    with the CasADi plant, as ``metacal simulate`` runs it (:func:`fly`).

    The true plant differs from ``vehicle`` by ``mismatch`` (``"paper"`` or ``"none"``);
    ``track`` is the measurement track (``imu``, ``velocity``, ``ideal``); ``controller`` is
    ``"dfbc"`` or ``"mpc"``; ``feedforward`` feeds ``d_hat`` to it (default: whenever an
    estimator is chosen, :func:`feeds_forward`).
    Returns the :class:`~metacal.sim.runner.RunLog` of the one rollout: arrays (1, T, ...)
    under flight-log names (``p``, ``v``, ``q``, ``omega``, ``accel``, ``d_hat``, ``d_true``,
    ``p_ref``, ...), times ``log.t`` (T,) s.
    """
    return fly(scenario, estimator, vehicle=vehicle, mismatch=mismatch, track=track,
               controller=controller, feedforward=feedforward, seed=seed, duration=duration,
               gains=gains, model_dir=model_dir).log
