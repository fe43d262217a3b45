"""Batch adapter of the MPC for the closed-loop runner (:mod:`metacal.sim.runner`).

B independent :class:`~metacal.mpc.rti.MPC` instances behind the runner's controller
interface, with an optional hot-standby fallback controller (e.g. the DFBC).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from metacal import MetacalError
from metacal.mpc.rti import MPC
from metacal.mpc.settings import NU, NX, STATUS_FALLBACK, HorizonReference, MPCSettings
from metacal.symbolic.params import QuadParams
from metacal.symbolic.types import Controller, FlatReference, ReferenceTrajectory


@dataclass
class MPCCommand:
    """Outer-loop output of :class:`BatchMPC` held over one control period (batch of B)."""

    u: np.ndarray                   # (B, 4) rotor thrusts from the MPC, N
    use_fallback: np.ndarray        # (B,) bool: rollouts whose solve fell back
    fallback_command: object = None  # the fallback controller's command (hot standby)


class BatchMPC:
    """B independent :class:`MPC` instances with the controller interface of
    :mod:`metacal.sim.runner`: ``reset(batch)``, ``outer(t, x (B, 13), ref, d_hat (B, 3)) ->
    MPCCommand``, ``inner(x (B, 13), command) -> (u (B, 4) N, saturated (B,) bool)``.

    The MPC needs the reference over its horizon, so it keeps the trajectory (``trajectory``
    argument or :meth:`set_trajectory`; an object with ``evaluate(t (B,)) -> sample`` with
    fields p, v, a, j (B, 3), yaw, yaw_rate (B,)); if ``ref`` passed to ``outer`` has an
    ``evaluate`` method it is used instead. Each step shifts the warm start by the time since
    the previous call (the control period, e.g. 0.02 s, is shorter than the MPC step).

    ``fallback`` is an optional controller with the same interface (e.g. the DFBC). It runs
    every step as a hot standby (so its integrators are current) and its rotor thrusts replace
    the MPC's in rollouts whose MPC status is ``fallback``. Without it the fallback is hover
    thrust. ``saturated`` means a rotor sits at a thrust limit (the MPC never exceeds them).
    ``status`` (B,), ``qp_iter`` (B,), ``solve_time`` (B,) s describe the last step;
    ``rejected`` (B,) counts the steps whose state or ``d_hat`` was not finite (answered by the
    fallback chain of :mod:`metacal.mpc.rti` without a solve, like the DFBC's rejected steps).
    """

    name = "mpc"

    def __init__(self, params: QuadParams, settings: MPCSettings | None = None, *,
                 trajectory: ReferenceTrajectory | None = None,
                 fallback: Controller | None = None, batch: int = 1):
        settings = MPCSettings() if settings is None else settings
        self.params, self.settings, self.fallback = params, settings, fallback
        self.trajectory = trajectory
        self._instances: list[MPC] = []
        self.reset(batch)

    def set_trajectory(self, trajectory: ReferenceTrajectory | None) -> None:
        """Track ``trajectory`` from the next :meth:`outer` call on."""
        self.trajectory = trajectory

    def reset(self, batch: int) -> None:
        """Start ``batch`` rollouts: cold-start every MPC instance (and the fallback)."""
        if isinstance(batch, bool) or not isinstance(batch, int | np.integer) or batch < 1:
            raise MetacalError(f"batch must be a positive integer, got {batch!r}")
        while len(self._instances) < batch:
            self._instances.append(MPC(self.params, self.settings))
        del self._instances[batch:]
        for m in self._instances:
            m.reset()
        self.batch = int(batch)
        self._t_last = None
        self.status = np.zeros(batch, dtype=int)
        self.qp_iter = np.zeros(batch, dtype=int)
        self.solve_time = np.zeros(batch)
        if self.fallback is not None:
            self.fallback.reset(batch)

    @property
    def rejected(self) -> np.ndarray:
        """(B,) steps per rollout whose inputs were not finite (class docstring)."""
        return np.array([m.rejected for m in self._instances], dtype=int)

    def horizon_reference(self, t: float | np.ndarray,
                          traj: ReferenceTrajectory) -> list[HorizonReference]:
        """Evaluate ``traj`` at ``t + k dt`` for k = 0..N, one reference per rollout."""
        N, dt, B = self.settings.horizon, self.settings.dt, self.batch
        t = np.broadcast_to(np.asarray(t, dtype=float), (B,))
        tk = (t[None, :] + dt * np.arange(N + 1)[:, None]).ravel()    # (N+1) * B, node-major
        try:
            s = traj.evaluate(tk)
            flat = True
            if any(np.shape(getattr(s, n)) != (tk.size, 3) for n in ("p", "v", "a", "j")) or \
                    any(np.shape(getattr(s, n)) != (tk.size,) for n in ("yaw", "yaw_rate")):
                raise ValueError
        except (ValueError, MetacalError):
            flat = False
        if flat:
            def stack(name: str, shape: tuple[int, ...]) -> np.ndarray:
                arr = np.reshape(np.asarray(getattr(s, name), dtype=float), (N + 1, B) + shape)
                return np.swapaxes(arr, 0, 1)
        else:   # trajectories that insist on batch-sized time arrays
            samples = [traj.evaluate(t + k * dt) for k in range(N + 1)]

            def stack(name: str, shape: tuple[int, ...]) -> np.ndarray:
                return np.stack([np.reshape(np.asarray(getattr(x, name), dtype=float),
                                            (B,) + shape) for x in samples], axis=1)
        p, v, a, j = (stack(n, (3,)) for n in ("p", "v", "a", "j"))
        yaw = stack("yaw", ())
        yaw_rate = stack("yaw_rate", ())
        return [HorizonReference(p[b], v[b], a[b], j[b], yaw[b], yaw_rate[b]) for b in range(B)]

    def outer(self, t: float | np.ndarray, x: np.ndarray, ref: FlatReference | ReferenceTrajectory,
              d_hat: np.ndarray) -> MPCCommand:
        """One MPC step per rollout (the :class:`~metacal.symbolic.types.Controller` outer loop).

        x (B, 13) measured state; ``ref`` the trajectory (or a sample of the stored one);
        d_hat (B, 3) m/s^2 world, held over the horizon. Returns the rotor command
        (:class:`MPCCommand`) with the fallback's command for rollouts whose MPC failed."""
        x = np.asarray(x, dtype=float)
        d_hat = np.asarray(d_hat, dtype=float)
        if x.shape != (self.batch, NX) or d_hat.shape != (self.batch, 3):
            raise MetacalError(f"need x ({self.batch}, 13) and d_hat ({self.batch}, 3), got "
                               f"{x.shape} and {d_hat.shape}")
        traj = ref if hasattr(ref, "evaluate") else self.trajectory
        if traj is None:
            raise MetacalError("the MPC needs the trajectory: pass trajectory= or call "
                               "set_trajectory()")
        t_scalar = float(np.max(t))
        elapsed = None if self._t_last is None else t_scalar - self._t_last
        self._t_last = t_scalar
        refs = self.horizon_reference(t, traj)
        u = np.empty((self.batch, NU))
        for b, m in enumerate(self._instances):
            r = m.step(x[b], refs[b], d_hat[b], elapsed=elapsed)
            u[b] = r.u
            self.status[b], self.qp_iter[b] = r.status, r.qp_iter
            self.solve_time[b] = r.solve_time
        fb_cmd = None
        if self.fallback is not None:
            ref0 = ref if not hasattr(ref, "evaluate") else traj.evaluate(
                np.broadcast_to(np.asarray(t, dtype=float), (self.batch,)))
            fb_cmd = self.fallback.outer(t, x, ref0, d_hat)
        return MPCCommand(u, self.status == STATUS_FALLBACK, fb_cmd)

    def inner(self, x: np.ndarray, command: MPCCommand) -> tuple[np.ndarray, np.ndarray]:
        """Rotor thrusts u (B, 4) N of ``command`` (the fallback's where the MPC failed), clipped
        to the thrust limits, and the (B,) flag of rotors at a limit."""
        u = command.u
        if self.fallback is not None:
            u_fb, _ = self.fallback.inner(x, command.fallback_command)
            u = np.where(command.use_fallback[:, None], u_fb, u)
        u = np.clip(u, self.params.thrust_min, self.params.thrust_max)
        tol = 1e-6 * max(1.0, self.params.thrust_max)
        sat = np.any((u <= self.params.thrust_min + tol) | (u >= self.params.thrust_max - tol),
                     axis=1)
        return u, sat
