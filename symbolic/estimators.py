"""Batched Python wrapper around the estimator step Functions of :mod:`metacal.symbolic.observers`.

:class:`Estimator` implements the runner's estimator interface (``reset(batch)``,
``step(meas, u_prev) -> d_hat``), builds the run-time parameter vector from
:class:`~metacal.symbolic.gains.Gains` (one set for all rollouts, or one per rollout), turns
samples with a missing measurement (NaN) into ``valid = 0`` (the state is held, the last
estimate repeated) and passes a missing thrust on as it is, with ``valid = 1``: the step's
guard skips that sample (counting it in ``invalid``) but keeps its measurement as the previous
sample. ``missing`` counts every sample with a missing measurement or thrust. Every run starts
from ``d_hat = 0``.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from metacal import MetacalError
from metacal.symbolic import observers as obs
from metacal.symbolic import registry
from metacal.symbolic.batch import BatchCache, BatchFunction
from metacal.symbolic.gains import DEFAULT_GAINS, Gains, check_period
from metacal.symbolic.params import QuadParams

if TYPE_CHECKING:
    from metacal.symbolic.measurement import Measurement
    from metacal.symbolic.representation import Representation


def param_vector(spec: obs.EstimatorSpec, gains: Gains) -> np.ndarray:
    """The run-time parameter vector of ``spec`` from ``gains`` (layout: spec.param_names, the
    gain blocks of :mod:`metacal.symbolic.registry`)."""
    return registry.param_vector(spec.param_names, spec.param_sizes, gains)


class Estimator:
    """A batched estimator. ``gains`` may be a single :class:`Gains` or a list (one per rollout,
    set at :meth:`reset`).

    ``period``: the loop period (s) the estimator will run at; when given, gains whose ``dt``
    differs are refused (:func:`~metacal.symbolic.gains.check_period`). The runner calls
    :meth:`check_period` with its own period in any case.
    """

    def __init__(self, name: str, params: QuadParams, gains: Gains = DEFAULT_GAINS,
                 track: str = "imu", *, representation: Representation | None = None,
                 drag_model: ca.Function | None = None,
                 form: str | None = None, compiled: bool | None = None,
                 period: float | None = None):
        self.name, self.params, self.track = name, params, track
        self.gains = gains
        if period is not None:
            check_period(gains, period)
        self.spec = obs.build_estimator_step(name, params, gains.dt, track,
                                             representation=representation,
                                             drag_model=drag_model, n_c=gains.adaptive.n_c,
                                             form=form)
        self._step = BatchCache(self.spec.step, compiled)
        self._needs_accel = track in ("imu", "ideal")
        self.reset(1)

    def reset(self, batch: int, gains: Gains | list[Gains] | None = None) -> None:
        """Start ``batch`` rollouts from the initial estimator state (``d_hat = 0``), with
        ``gains`` (one for all, or one per rollout; default: the current gains)."""
        if gains is not None:
            self.gains = gains
        g = self.gains if isinstance(self.gains, list) else [self.gains] * batch
        if len(g) != batch:
            raise MetacalError(f"{len(g)} gain sets for a batch of {batch}")
        for gi in g:
            if gi.dt != g[0].dt or gi.adaptive.n_c != self.spec_n_c:
                raise MetacalError("all gain sets of a batch must share dt and n_c with the "
                                   "built estimator")
        self.pvec = np.stack([param_vector(self.spec, gi) for gi in g])
        self.state = np.tile(self.spec.x0, (batch, 1))
        self.missing = np.zeros(batch, dtype=int)

    def _count(self, block: str) -> np.ndarray:
        return self.state[:, self.spec.state_slices[block]][:, 0].astype(int)

    @property
    def gated(self) -> np.ndarray:
        """(B,) samples rejected by the innovation gate since :meth:`reset`."""
        return self._count("n_gated")

    @property
    def invalid(self) -> np.ndarray:
        """(B,) samples flagged valid but non-finite or physically impossible (rejected inside
        the step Function) since :meth:`reset`."""
        return self._count("n_invalid")

    @property
    def dt(self) -> float:
        """The sample time (s) the step Function and its gains were built for."""
        g = self.gains[0] if isinstance(self.gains, list) else self.gains
        return g.dt

    def check_period(self, period: float) -> None:
        """Refuse to run in a loop whose period (s) differs from the gains' ``dt``."""
        g = self.gains if isinstance(self.gains, list) else [self.gains]
        for gi in g:
            check_period(gi, period)

    @property
    def spec_n_c(self) -> int:
        """Concurrent-learning buffer length of the gains, samples."""
        g = self.gains[0] if isinstance(self.gains, list) else self.gains
        return g.adaptive.n_c

    def batch_function(self, B: int) -> BatchFunction:
        """The (compiled when enabled) step Function at batch size ``B`` that :meth:`step`
        calls (:class:`metacal.symbolic.batch.BatchFunction`)."""
        return self._step.for_batch(B)

    def step(self, meas: Measurement, u_prev: np.ndarray) -> np.ndarray:
        """meas: :class:`~metacal.symbolic.measurement.Measurement` (B rows); u_prev (B,4) N.
        Returns d_hat (B,3) m/s^2 world."""
        B = meas.batch
        accel = meas.accel if meas.accel is not None else np.zeros((B, 3))
        y = np.concatenate([meas.p, meas.v, meas.q, meas.omega, accel], axis=1)
        u = np.asarray(u_prev, dtype=float)
        needed = y if self._needs_accel else y[:, :13]
        valid = np.all(np.isfinite(needed), axis=1)
        self.missing += ~(valid & np.all(np.isfinite(u), axis=1))
        y = np.where(np.isfinite(y), y, 0.0)
        # a missing thrust stays missing: the step's guard skips the sample but keeps its
        # usable measurement as the previous sample's (a velocity difference follows)
        u = np.where(valid[:, None], u, 0.0)
        self.state, d_hat = self._step(self.state, y, u, self.pvec, valid.astype(float))
        return d_hat


def build_estimator(name: str, params: QuadParams, track: str = "imu", gains: Gains | None = None,
                    model_dir: str | Path | None = None, drag_dir: str | Path | None = None,
                    **kwargs: object) -> Estimator:
    """An :class:`Estimator` by name (:mod:`metacal.symbolic.registry`). The meta-* estimators
    load the representation artifact ``model_dir`` (default: the shipped ``models/default``)
    and, without ``gains``, run with the gains it carries for them and ``track``
    (:func:`metacal.symbolic.representation.carried_gains`) when it carries some;
    ``vanilla-nn`` the learned drag model ``drag_dir`` (default ``models/drag``). Otherwise
    ``gains`` default to :data:`~metacal.symbolic.gains.DEFAULT_GAINS`. ``kwargs`` go to
    :class:`Estimator` (e.g. ``period``, the loop period in s)."""
    needs = registry.info(name).needs
    rep = drag = None
    if needs is not None:
        from metacal.symbolic import representation as rp

        if needs == registry.DRAG_MODEL:
            drag = rp.load_drag_model(drag_dir or rp.default_drag_dir())
        else:
            rep = rp.load_representation(model_dir or rp.default_model_dir())
            own = rp.carried_gains(model_dir, name, track) if gains is None else None
            gains = Gains.load_toml(own) if own is not None else gains
    return Estimator(name, params, gains or DEFAULT_GAINS, track, representation=rep,
                     drag_model=drag, **kwargs)
