"""The frame every estimator step Function shares: its state layout, the measurement vector,
and the hold / initialize / re-initialize / gating logic (:class:`Builder`).

The laws themselves are in :mod:`metacal.symbolic.observers`; see its module docstring for
the Function signature, the state tail (:data:`STATE_TAIL`) and the guards
(:mod:`metacal.symbolic.guard`).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from metacal import MetacalError
from metacal.symbolic import dmeas, guard, registry
from metacal.symbolic.measurement import TRACKS
from metacal.symbolic.params import QuadParams
from metacal.symbolic.quadrotor import nominal_acceleration
from metacal.symbolic.types import CasadiExpr

NY = 16
Y = {"p": slice(0, 3), "v": slice(3, 6), "q": slice(6, 10), "omega": slice(10, 13),
     "accel": slice(13, 16)}
VELOCITY_DMEAS_CUTOFF = 20.0   # rad/s
D_MAX = 100.0                  # m/s^2: every estimate and observer state is clipped to this
STATE_TAIL = ("gate_s2", "gate_streak", "n_gated", "n_invalid", "gap", "prev_ok", "d_last",
              "initialized")
"""The blocks every estimator state ends with (see :mod:`metacal.symbolic.observers`)."""


@dataclass(frozen=True)
class EstimatorSpec:
    """What a built estimator needs from the caller: sizes, param layout, the Function."""

    name: str
    step: ca.Function
    n_state: int
    param_names: tuple          # names of the param blocks, in order (the registry's blocks)
    param_sizes: tuple
    x0: np.ndarray              # (n_state,) initial state
    state_slices: dict = None   # block name -> slice of the state vector


class Builder:
    """Collects state blocks and builds the step Function with the hold / initialize /
    re-initialize / gating logic (module docstring)."""

    def __init__(self, name: str, params: QuadParams, dt: float, track: str,
                 k: int | None = None):
        if track not in TRACKS:
            raise MetacalError(f"unknown sensing track {track!r}; choose from {', '.join(TRACKS)}")
        if not dt > 0:
            raise MetacalError(f"estimator dt must be positive, got {dt}")
        self.name, self.params, self.dt, self.track = name, params, dt, track
        # the gain blocks are declared once, in the registry; the laws take them by name
        self.blocks = {n: ca.SX.sym(n, registry.block_size(n, k))
                       for n in registry.info(name).blocks}
        self.used: set[str] = set()
        self.y = ca.SX.sym("y", NY)
        self.u_prev = ca.SX.sym("u_prev", 4)
        self.thrust = ca.sum1(self.u_prev)       # X mixer: collective thrust = sum of rotors
        self.states, self.names, self.next, self.init_vals, self.reinit_vals = [], [], [], [], []
        self.init = ca.SX.sym("initialized")  # 0 at the first valid sample, then 1
        self.gap = ca.SX.sym("gap")           # 1 when the last sample was not used
        # 1 when the last sample's measurement is stored in the previous-sample blocks: it was
        # used, or its measurement was usable though the sample was not (a missing thrust, a
        # rejected innovation), so a velocity difference over the last interval exists even
        # where the laws restart after a gap
        self.prev_ok = ca.SX.sym("prev_ok")
        self.has_prev = self.init * self.prev_ok
        self.d_last = ca.SX.sym("d_last", 3)
        # the last estimate an observer restarts from after a gap: d_last, unless the output
        # takes a share of the measurement (then the estimate without it, a state of the law)
        self.estimate_last: ca.SX | None = None
        self.innovation_from = "velocity" if track == "velocity" else "accel"
        self._prev: dict[str, ca.SX] = {}
        self._d_meas: CasadiExpr | None = None     # the velocity track's filtered d_meas, once
        self._dm_filt: ca.SX | None = None         # and its state

    def state(self, name: str, n: int, init_value: CasadiExpr,
              reinit: CasadiExpr | None = None) -> ca.SX:
        """A state block; ``init_value`` (expression of y) is its value at the first sample,
        ``reinit`` (default: keep the state) its value at the first sample after a gap."""
        s = ca.SX.sym(name, n)
        self.states.append(s)
        self.names.append(name)
        self.init_vals.append(init_value)
        self.reinit_vals.append(s if reinit is None else reinit)
        return s

    def set_next(self, s: ca.SX, value: CasadiExpr) -> None:
        """Declare ``value`` (an expression of this step) as the next value of state block ``s``."""
        self.next.append((s, value))

    def param(self, name: str) -> ca.SX:
        """The gain block ``name`` (declared in :mod:`metacal.symbolic.registry`)."""
        if name not in self.blocks:
            raise RuntimeError(f"{self.name}: gain block {name!r} is not in its registry entry")
        self.used.add(name)
        return self.blocks[name]

    def sig(self, key: str) -> ca.SX:
        """The current measured signal ``key`` (a slice of ``y``, see :data:`Y`)."""
        return self.y[Y[key]]

    def prev(self, key: str) -> ca.SX:
        """The previous sample of signal ``key`` (one state block per signal, shared by every
        law): the last sample whose measurement was usable, used or not (``prev_ok``: its
        thrust missing, its innovation rejected); re-initialized to the current sample after a
        gap without one."""
        if key not in self._prev:
            s = self.state(f"prev_{key}", self.sig(key).shape[0], self.sig(key))
            self.reinit_vals[-1] = ca.if_else(self.prev_ok, s, self.sig(key))
            self.set_next(s, self.sig(key))
            self._prev[key] = s
        return self._prev[key]

    def measured(self) -> CasadiExpr:
        """1 where this sample has a disturbance measurement of its own: always on the
        ``imu``/``ideal`` track, where a velocity difference exists (``has_prev``) on the
        ``velocity`` track -- where a law may learn from ``d_meas``."""
        return ca.SX(1) if self.track in ("imu", "ideal") else self.has_prev

    def a_nominal(self, q: CasadiExpr, v: CasadiExpr) -> CasadiExpr:
        """The nominal model ``g + (T/m) R(q) e3 + a_drag(q, v)`` with the last applied
        thrust (:func:`~metacal.symbolic.quadrotor.nominal_acceleration`), m/s^2 world."""
        return nominal_acceleration(q, v, self.thrust, self.params)

    def velocity_difference(self) -> CasadiExpr:
        """The raw velocity-track ``d_meas`` over the last interval (garbage unless
        ``has_prev``)."""
        return dmeas.from_velocity(self.prev("v"), self.sig("v"), self.prev("q"), self.thrust,
                                   self.params, self.dt)

    def d_meas(self) -> CasadiExpr:
        """The disturbance measurement of this track (see module docstring); one filter
        state however often it is asked for."""
        if self.track in ("imu", "ideal"):
            return self.raw_d_meas()
        if self._d_meas is not None:
            return self._d_meas
        filt = self._dm_filt = self.state("dm_filt", 3, ca.DM.zeros(3))
        alpha = 1 - np.exp(-VELOCITY_DMEAS_CUTOFF * self.dt)
        # no velocity difference exists at the first sample or after a gap: the filter holds
        filt_next = filt + alpha * self.has_prev * (self.velocity_difference() - filt)
        self.set_next(filt, filt_next)
        self._d_meas = filt_next
        return filt_next

    def held_d_meas(self) -> CasadiExpr:
        """The disturbance measurement known at this sample without a fresh velocity
        difference: on the velocity track the filtered ``d_meas`` as it stood before this
        sample (the filter holds over a gap), on the ``imu``/``ideal`` track this sample's
        own. A state reference: for a block's re-initialization value after a gap."""
        if self.track in ("imu", "ideal"):
            return self.raw_d_meas()
        self.d_meas()
        return self._dm_filt

    def raw_d_meas(self) -> CasadiExpr:
        """The unfiltered disturbance measurement of this sample (m/s^2 world; the
        ``d_meas`` representation signal): the accelerometer's on the ``imu``/``ideal`` track,
        the last velocity difference on the ``velocity`` track (zero when there is no
        previous sample) -- what :func:`metacal.formats.flightlog.disturbance_measurement`
        computes offline."""
        if self.track in ("imu", "ideal"):
            return dmeas.from_imu(self.sig("q"), self.sig("accel"), self.thrust, self.params,
                                  self.sig("v"))
        return self.has_prev * self.velocity_difference()

    def innovation(self) -> CasadiExpr:
        """``r_k``: this estimator's disturbance measurement minus its last estimate (zero
        where no measurement exists yet), m/s^2 -- what the gate tests."""
        if self.innovation_from == "accel":
            return dmeas.from_imu(self.sig("q"), self.sig("accel"), self.thrust, self.params,
                                  self.sig("v")) - self.d_last
        return self.has_prev * (self.velocity_difference() - self.d_last)

    def _measurement_usable(self, valid: ca.SX) -> CasadiExpr:
        """1 when the sample's measurement (not its thrust) is usable: flagged valid, finite
        in the signals this estimator uses, a physically possible quaternion."""
        used = self.y if self.innovation_from == "accel" else self.y[:13]
        return valid * guard.all_finite(used) * guard.plausible_quaternion(self.sig("q"))

    def _thrust_usable(self) -> CasadiExpr:
        """1 when the sample's thrust is finite and physically possible; with
        :meth:`_measurement_usable` the sample is usable (:mod:`metacal.symbolic.guard`)."""
        return guard.all_finite(self.u_prev) * guard.plausible_thrust(self.thrust,
                                                                      self.params.thrust_max)

    def build(self, d_hat: CasadiExpr) -> EstimatorSpec:
        """Close the law with its estimate ``d_hat`` (3,) m/s^2 world: add the guards, the gate
        and the state updates and return the :class:`EstimatorSpec` (step Function and layout)."""
        d_last, valid = self.d_last, ca.SX.sym("valid")
        gate_s2, streak = ca.SX.sym("gate_s2"), ca.SX.sym("gate_streak")
        n_gated, n_invalid = ca.SX.sym("n_gated"), ca.SX.sym("n_invalid")
        nexts = dict((id(s), v) for s, v in self.next)
        missing = [s for s in self.states if id(s) not in nexts]
        if missing:
            raise RuntimeError(f"state blocks without update: {[str(m) for m in missing]}")
        unused = sorted(set(self.blocks) - self.used)
        if unused:
            raise RuntimeError(f"{self.name}: registry gain blocks not used: {unused}")
        d_hat = ca.fmin(ca.fmax(d_hat, -D_MAX), D_MAX)
        core = ca.vertcat(*[nexts[id(s)] for s in self.states])
        first = 1 - self.init
        r = self.innovation() if self.name != "none" else ca.DM.zeros(3)
        # On the first valid sample the state blocks take their init values, after a gap
        # their re-init values (velocity differences restart), then update.
        if self.states:
            start = ca.vertcat(*self.states)
            as_expr = [ca.DM(v) if isinstance(v, np.ndarray) else v for v in self.init_vals]
            s_init = ca.if_else(first, ca.vertcat(*as_expr),
                                ca.if_else(self.gap, ca.vertcat(*self.reinit_vals), start))
            core, d_hat, r = ca.substitute([core, d_hat, r], [start], [s_init])
        measurable = self._measurement_usable(valid)
        usable = measurable * self._thrust_usable()
        passed, s2_next = guard.innovation_gate(r, gate_s2, streak, first)
        use = usable * passed
        rejected = usable * (1 - passed)
        # a sample not used whose measurement is usable (its thrust missing or impossible, its
        # innovation rejected) keeps that measurement as the previous sample: the next velocity
        # difference exists, so after a rejection the next sample is tested too and the gate's
        # rejection streak can reach its bound (accepting a sample without a difference reset
        # it: a lasting step beyond the gate was never followed on the velocity track)
        partial = measurable * (1 - use)
        prev_ids = {id(s): key for key, s in self._prev.items()}
        held_states = [ca.if_else(partial, self.sig(prev_ids[id(s)]), s) if id(s) in prev_ids
                       else s for s in self.states]
        accepted = ca.vertcat(core, s2_next, 0, n_gated, n_invalid, 0, 1, d_hat, 1)
        held = ca.vertcat(*held_states, gate_s2, streak + rejected, n_gated + rejected,
                          n_invalid + valid * (1 - usable), 1, partial, d_last, self.init)
        state_next = ca.if_else(use, accepted, held)
        d_out = ca.if_else(use, d_hat, d_last)
        tail = [gate_s2, streak, n_gated, n_invalid, self.gap, self.prev_ok, d_last, self.init]
        state = ca.vertcat(*self.states, *tail)
        pvec = ca.vertcat(*self.blocks.values()) if self.blocks else ca.SX.sym("params", 0)
        fn = ca.Function(self.name.replace("-", "_") + "_step",
                         [state, self.y, self.u_prev, pvec, valid],
                         [state_next, d_out], ["state", "y", "u_prev", "params", "valid"],
                         ["state_next", "d_hat"])
        n_state = state.shape[0]
        x0 = np.zeros(n_state)
        slices, off = {}, 0
        for name, s in zip([*self.names, *STATE_TAIL], [*self.states, *tail]):
            slices[name] = slice(off, off + s.shape[0])
            off += s.shape[0]
        return EstimatorSpec(self.name, fn, n_state, tuple(self.blocks),
                             tuple(p.shape[0] for p in self.blocks.values()), x0, slices)
