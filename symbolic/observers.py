"""Disturbance estimators as CasADi Functions with an explicit, fixed-size state.

Every estimator is one ``casadi.Function``::

    step(state, y, u_prev, params, valid) -> (state_next, d_hat)

- ``y`` (16,) the measurement ``[p_w (3) m, v_w (3) m/s, q (4) wxyz, omega_b (3) rad/s,
  accel_b (3) m/s^2]`` (accel ignored on the velocity track; see :data:`Y`);
- ``u_prev`` (4,) rotor thrusts (N) applied over the last sample interval;
- ``params`` the gains as a run-time vector (so one compiled Function serves any gains and a
  batch may carry different gains per rollout; layouts in :class:`EstimatorSpec`);
- ``valid`` 1 when the sample is usable, 0 when it is missing (NaN): the state is then held and
  the last estimate repeated.

The state always ends with :data:`STATE_TAIL`: the innovation gate's running scale
``gate_s2`` and reject streak, the counts ``n_gated`` (samples rejected by the gate) and
``n_invalid`` (samples flagged valid but non-finite or physically impossible), the ``gap`` flag
(1 when the last sample was not used), ``prev_ok`` (1 when the last sample's measurement is
kept as the previous sample: it was used, or its thrust or innovation was not), the last estimate
``d_last`` (3) and an "initialized" flag. The first valid sample initializes the windows
consistently (filled with that sample) and the estimate starts at ``d_hat = 0``.

Guards (:mod:`metacal.symbolic.guard`, inside the Function, so the generated C has them): a
sample flagged valid is still treated as missing when a signal the estimator uses is not
finite, the thrust or the quaternion is physically impossible, or its innovation (the
disturbance measurement minus the last estimate) fails the gate. After any unused sample the
velocity differences restart at the next used one (no difference across a gap: no spike):
the previous-sample blocks, the L1 predictor and the representation window re-initialize
from that sample, the auxiliary observer variable restarts where the last estimate left off,
and filters hold for that one sample. A sample not used whose measurement is usable (its
thrust missing, as a delayed throttle after a gap, or its innovation rejected by the gate)
keeps its measurement as the previous sample, so the next one has a velocity difference (the
L1 predictor and the auxiliary variable restart from the kept sample) and the gate's
rejection streak counts on (a lasting step beyond the gate is forced in after the bounded
streak on the velocity track too). No law learns where no measurement exists: on the
velocity track the buffers and the least squares skip a used sample without a velocity
difference.

Disturbance measurement (``d_meas``, :mod:`metacal.symbolic.dmeas`): on the IMU track from the
specific force (no delay); on the velocity track from velocity differences through a first-order
low-pass with cutoff :data:`~metacal.symbolic.builder.VELOCITY_DMEAS_CUTOFF` (rad/s) -- lag
about 1/cutoff + h/2. The ``meta-*`` estimators fit theta to the label their representation's
base learner was trained with: a representation trained on the velocity track (``meta.json``
``support_labels``, :attr:`~metacal.symbolic.representation.Representation.raw_velocity_labels`,
e.g. ``train --logs --track velocity``) saw the *raw* velocity difference, so online they fit
the raw measurement (:meth:`~metacal.symbolic.builder.Builder.raw_d_meas`) and the low-pass's
lag does not enter the model's estimate (their least squares and buffers average the noise);
one trained on the IMU track's much cleaner labels (or a mix), or a representation object
without that attribute, fits the filtered ``d_meas``, the closer of the two to what it saw.
On the IMU track the two are the same. The FC observer on top and the other estimators use
the filtered ``d_meas``.

Equations (h the sample time, ``K`` the discrete observer gain, ``h L`` for "euler" or
``I - expm(-h L)`` for "exact", ``Phi_k = blockdiag(phi_k^T, phi_k^T, phi_k^T)``, theta ordered
axis-major):

- ``hold``: ``d_hat_k = d_meas_k``; ``mean-n``: mean of the last ``n`` values of ``d_meas``.
- ``do`` (first-order disturbance observer) and the feedback-calibrated (FC) observer, with
  ``w = d_hat - d_model``: accelerometer form
  ``w_k = w_{k-1} + K (d_meas_k - d_model_k - w_{k-1})``,
  ``d_hat_k = d_model_k + w_k``; auxiliary-variable form (paper eq. 10, velocity only, no state
  derivative): ``xi_k = xi_{k-1} - K (xi_{k-1} + d_model_{k-1} + (K/h) v_{k-1} + a_nom_{k-1})``,
  ``d_hat_k = d_model_k + (K/h) v_k + xi_k`` where ``a_nom = g + (T/m) R e3 + a_drag_nominal``
  (:func:`~metacal.symbolic.quadrotor.nominal_acceleration`); with ``K = hL`` this
  is the forward-Euler discretization of eq. 10. The DO is the FC observer with ``d_model = 0``.
- ``l1``: velocity predictor ``v^_{k+1} = v^_k + h (a_nom_k + sigma_k + a_s (v^_k - v_k))``,
  piecewise-constant adaptation ``sigma_k = -a_s e^{a_s h} / (e^{a_s h} - 1) (v^_k - v_k)``,
  output ``d_hat`` = first-order low-pass of ``sigma`` with bandwidth ``cutoff``.
- ``meta-adapt``: ``d_hat_k = Phi(z_k) theta_k`` with the concurrent-learning law (correct sign,
  docs/paper.md 8.6) over a buffer of the last ``n_c`` pairs ``(phi_i, d_meas_i)`` (the label
  above, the current one included):
  ``theta_k = Proj(theta_{k-1} + h [c_k P sum_i Phi_i^T (d_meas_i - Phi_i theta_{k-1})
  - sigma theta_{k-1}])``, ``Proj`` scaling onto ``||theta|| <= theta_max``, with
  ``c_k = min(1, n_c k / sum_i ||phi_i||^2)``: 1 while the features are within the
  ``|phi_j| <= 1`` the sample-time certificate assumes (any tanh basis), less when a linear
  feature carries the buffer's excitation beyond ``n_c k``.
- ``meta-adapt-fc``: the same, then the FC observer with ``d_model_k = Phi_k theta_k``.
- ``meta-ls-fc``: theta from exponentially weighted ridge least squares with forgetting
  ``lambda_f`` toward the prior ``theta0`` (zero without one), in information form with a
  regularization ``lam`` that does not fade (covariance bounded by ``I / lam`` and trace
  <= ``p_max``), one ``k x k`` information matrix shared by the three axes (``Phi`` is
  block-diagonal), theta projected onto ``||theta|| <= theta_max``; then the FC observer.
  ``meta-ls-window`` is the naive per-step ridge solve over the last ``n_c`` samples (the
  authors' variant, docs/paper.md 8.4), kept for comparison.
- ``vanilla-nn``: the DO on top of a fixed learned model ``d_model = drag_model(x_meas)``.

Every ``meta-*`` output then takes a share of a disturbance measurement ``y`` (``d_meas`` of the
track, the one ``hold`` outputs, or with ``observer.share_source = "raw"`` the raw velocity
difference without its low-pass and its lag), set by how far the model's recent residual
exceeds the measurement's noise: a scalar Kalman filter per axis of the model's residual
``e`` as a first-order autoregression (correlation ``phi = exp(-h / share_corr)`` per sample,
0 at ``share_corr = 0``) seen through white noise of variance ``n = observer.share_noise``.
With ``r_k = y_k - d_hat_k``, ``s_k = s_{k-1} + a (r_k^2 - s_{k-1})`` (``a = min(1, h /
share_tau)``, ``s_0 = n``), ``m = max(s_{k-1} - n, 0)`` the residual's variance beyond the
noise, ``Q = m (1 - phi^2)``:
``e^-_k = phi e_{k-1}``, ``P^-_k = phi^2 P_{k-1} + Q``, ``g_k = P^-_k / (P^-_k + n)``,
``e_k = e^-_k + g_k (r_k - e^-_k)``, ``P_k = (1 - g_k) P^-_k``, and the output is
``d_hat_k + e_k``. At ``share_corr = 0`` that is ``d_hat_k + beta_k r_k`` with ``beta_k = m /
(m + n)``. Where no fresh velocity difference exists (the first sample, the first after a
gap) ``s`` is not updated, and the raw measurement's place is taken by the filtered
``d_meas``, which holds its last value there. ``n = 0`` (the default) is no share;
``metacal tune --logs`` measures ``n`` on the logs and chooses ``share_corr`` and
``share_source``. Where the model
explains the measurement up to its noise the share is 0; where the model's error grows beyond
it (a wind stronger than in training) the output moves toward the measurement, as the Kalman
gain between the two says. The share feeds no law: every stability property holds.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from metacal import MetacalError
from metacal.symbolic import registry, window
from metacal.symbolic.builder import D_MAX, NY, STATE_TAIL, Builder, EstimatorSpec, Y
from metacal.symbolic.params import QuadParams
from metacal.symbolic.quadrotor import thrust_acceleration
from metacal.symbolic.representation import blockdiag_phi, theta_matrix
from metacal.symbolic.types import CasadiExpr

if TYPE_CHECKING:
    from metacal.symbolic.representation import Representation

__all__ = ["D_MAX", "ESTIMATOR_NAMES", "NEEDS_MODEL", "NY", "STATE_TAIL", "Y", "EstimatorSpec",
           "build_estimator_step", "ridge_window"]

def _clip(x: CasadiExpr, lim: float = D_MAX) -> CasadiExpr:
    return ca.fmin(ca.fmax(x, -lim), lim)


def _observer(b: Builder, d_model: CasadiExpr, d_model_prev: CasadiExpr | None = None,
              form: str = "accelerometer") -> CasadiExpr:
    """FC observer on top of ``d_model`` (zero for the DO). Returns d_hat_k."""
    K = ca.reshape(b.param("K"), 3, 3)
    if form == "auxiliary":
        if b.track != "velocity":
            raise MetacalError("the auxiliary-variable form is for the velocity track")
        v, v_prev, q_prev = b.sig("v"), b.prev("v"), b.prev("q")
        dm_prev = b.state("fc_dmodel_prev", 3, d_model, d_model)
        # after a gap xi restarts so that w = d_hat - d_model continues from the last estimate
        last = b.d_last if b.estimate_last is None else b.estimate_last
        # (with a stored previous sample the first update runs from it: v_prev, not v)
        v_from = ca.if_else(b.prev_ok, v_prev, v)
        xi = b.state("xi", 3, -ca.mtimes(K, v) / b.dt,
                     last - dm_prev - ca.mtimes(K, v_from) / b.dt)
        # u_prev is the thrust applied over [t_{k-1}, t_k): a_nom_{k-1} uses it with R_{k-1}
        xi_k = xi - b.has_prev * ca.mtimes(K, xi + dm_prev + ca.mtimes(K, v_prev) / b.dt
                                           + b.a_nominal(q_prev, v_prev))
        xi_k = _clip(xi_k, 1e6)
        b.set_next(xi, xi_k)
        b.set_next(dm_prev, d_model)
        return d_model + ca.mtimes(K, v) / b.dt + xi_k
    dm = b.d_meas()
    w = b.state("w", 3, ca.DM.zeros(3))
    w_k = _clip(w + ca.mtimes(K, dm - d_model - w))
    b.set_next(w, w_k)
    return d_model + w_k


def _phi_window(b: Builder, rep: Representation) -> CasadiExpr:
    """Push the newest representation sample into the z window; return phi(z_k) (k,)."""
    parts, first, restart = [], [], []     # this sample; as the window starts, restarts
    for name in rep.signals:
        if name == "thrust_acc":
            part = thrust_acceleration(b.sig("q"), b.thrust, b.params.mass)
        elif name == "d_meas_prev":
            # no velocity difference at the first sample: zero; after a gap the window
            # restarts from the measurement held over it, not from zero (training never sees
            # a window of zeros: its tasks are runs of usable samples)
            held = b.held_d_meas()
            start = held if b.track in ("imu", "ideal") else ca.DM.zeros(3)
            part = b.state("phi_dmeas_prev", 3, start, held)
            b.set_next(part, ca.if_else(b.has_prev, b.raw_d_meas(), held))
            first.append(start)
            restart.append(held)
            parts.append(part)
            continue
        elif name in Y:
            part = b.sig(name)
        else:
            raise MetacalError(f"representation signal {name!r} is not measured; "
                               f"available: {', '.join([*Y, 'thrust_acc', 'd_meas_prev'])}")
        parts.append(part)
        first.append(part)
        restart.append(part)
    s_k = ca.vertcat(*parts)
    L = rep.history + 1
    z = b.state("z", s_k.shape[0] * L, window.fill(ca.vertcat(*first), L),
                window.fill(ca.vertcat(*restart), L))
    z_k = window.push(z, s_k)
    b.set_next(z, z_k)
    return rep.phi(z_k)


def _prior(rep: Representation) -> np.ndarray:
    """The representation's prior ``theta0`` (3k,), zeros when it has none."""
    prior = getattr(rep, "prior", None)
    return np.zeros(3 * rep.k) if prior is None else np.asarray(prior, dtype=float)


def _project(theta: CasadiExpr, theta_max: CasadiExpr) -> CasadiExpr:
    """Scale ``theta`` onto the ball ``||theta|| <= theta_max``."""
    return theta * ca.fmin(1, theta_max / (ca.norm_2(theta) + 1e-12))


def _cl_theta(b: Builder, rep: Representation, phi: CasadiExpr, dm: CasadiExpr) -> CasadiExpr:
    """Concurrent-learning update; returns theta_k (3k,)."""
    k = rep.k
    n_c = b.n_c
    P = b.param("P")
    sigma = b.param("leakage")
    theta_max = b.param("theta_max")
    buf = b.state("cl_buffer", (k + 3) * n_c, ca.DM.zeros((k + 3) * n_c))
    count = b.state("cl_count", 1, ca.DM.zeros(1))
    theta0 = ca.DM(_prior(rep))
    theta = b.state("theta", 3 * k, theta0)
    # a sample enters the buffer only with a measurement of its own (none right after a gap
    # on the velocity track: no velocity difference, not a zero one)
    meas = b.measured()
    buf_k = ca.if_else(meas, window.push(buf, ca.vertcat(phi, dm)), buf)
    count_k = ca.if_else(meas, ca.fmin(count + 1, n_c), count)
    samples = ca.reshape(buf_k, k + 3, n_c)           # columns: oldest .. newest
    Phi_s, D_s = samples[:k, :].T, samples[k:, :].T   # (n_c, k), (n_c, 3)
    # only the filled part of the buffer counts: mask older empty slots
    mask = ca.vertcat(*[ca.if_else(n_c - i <= count_k, 1, 0) for i in range(n_c)])
    Theta = ca.reshape(theta, k, 3)
    resid = (D_s - ca.mtimes(Phi_s, Theta)) * ca.repmat(mask, 1, 3)
    grad = ca.reshape(ca.mtimes(Phi_s.T, resid), 3 * k, 1)
    # the sample-time certificate bounds the buffer's excitation by s_max = n_c k (features
    # |phi_j| <= 1); a feature beyond it (a linear block in a stronger wind) scales the step
    # back to that excitation, so the certified contraction holds for any feature value
    power = ca.sumsqr(Phi_s * ca.repmat(mask, 1, k))
    scale = ca.fmin(1, (n_c * k) / ca.fmax(power, 1e-12))
    theta_new = _project(theta + b.dt * (scale * P * grad - sigma * (theta - theta0)),
                         theta_max)
    b.set_next(buf, buf_k)
    b.set_next(count, count_k)
    b.set_next(theta, theta_new)
    return theta_new


def _rls_theta(b: Builder, rep: Representation, phi: CasadiExpr, dm: CasadiExpr) -> CasadiExpr:
    """Exponentially weighted ridge least squares toward the prior, in information form::

        R_k = f R_{k-1} + phi_k phi_k^T + (1 - f) lam_e I,       R_0 = lam_e I
        Theta_k = R_k^-1 (f R_{k-1} Theta_{k-1} + phi_k d_meas_k^T + (1 - f) lam_e Theta0)

    i.e. ``argmin sum_i f^(k-i) ||d_meas_i - Phi_i theta||^2 + lam_e ||theta - theta0||^2`` with
    a regularization that does not fade with the forgetting (``R_k >= lam_e I`` always, so
    the covariance ``R^-1`` is bounded without excitation: no wind-up), ``lam_e = max(lam,
    k / p_max)`` (the covariance trace bound is a floor on the regularization), one ``k x k``
    information matrix shared by the three axes; theta projected onto ``||theta|| <=
    theta_max`` (as the concurrent-learning law)."""
    k = rep.k
    lam = b.param("lam")
    forget = b.param("forgetting")
    p_max = b.param("p_max")
    theta_max = b.param("theta_max")
    lam_e = ca.fmax(lam, k / p_max)
    theta = b.state("theta", 3 * k, ca.DM(_prior(rep)))
    Rc = b.state("rls_info", k * k, ca.DM.zeros(k * k))
    Rm = ca.reshape(Rc, k, k)
    Rm = ca.if_else(ca.trace(Rm) <= 0, lam_e * ca.DM.eye(k), Rm)   # R_0 = lam_e I at start
    Theta = ca.reshape(theta, k, 3)
    Theta0 = ca.DM(theta_matrix(_prior(rep), k))
    R_new = forget * Rm + ca.mtimes(phi, phi.T) + (1 - forget) * lam_e * ca.DM.eye(k)
    R_new = 0.5 * (R_new + R_new.T)
    rhs = (forget * ca.mtimes(Rm, Theta) + ca.mtimes(phi, dm.T)
           + (1 - forget) * lam_e * Theta0)
    Theta_new = ca.solve(R_new, rhs)
    # no update without a measurement of its own (no velocity difference after a gap)
    meas = b.measured()
    theta_new = ca.if_else(meas, _project(ca.reshape(Theta_new, 3 * k, 1), theta_max), theta)
    b.set_next(theta, theta_new)
    b.set_next(Rc, ca.if_else(meas, ca.reshape(R_new, k * k, 1), Rc))
    return theta_new


def ridge_window(Phi_s: CasadiExpr, D_s: CasadiExpr, lam: CasadiExpr | float,
                 theta0: np.ndarray | None = None) -> CasadiExpr:
    """Batch ridge per axis over the buffer: argmin ||Phi_s Theta - D_s||^2 + lam ||Theta -
    Theta0||^2 (CasADi; ``theta0`` (3k,) axis-major, default 0). Phi_s (n, k), D_s (n, 3) ->
    Theta (k, 3). The numpy twin used offline is :func:`metacal.training.dataset.ridge_theta`
    (same shared Gram matrix)."""
    k = Phi_s.shape[1]
    rhs = ca.mtimes(Phi_s.T, D_s)
    if theta0 is not None:
        rhs = rhs + lam * ca.DM(theta_matrix(theta0, k))
    return ca.solve(ca.mtimes(Phi_s.T, Phi_s) + lam * ca.DM.eye(k), rhs)


def _window_ls_theta(b: Builder, rep: Representation, phi: CasadiExpr,
                     dm: CasadiExpr) -> CasadiExpr:
    k, n_c = rep.k, b.n_c
    lam = b.param("lam")
    buf = b.state("ls_buffer", (k + 3) * n_c, ca.DM.zeros((k + 3) * n_c))
    # a sample enters the window only with a measurement of its own (as the CL buffer)
    buf_k = ca.if_else(b.measured(), window.push(buf, ca.vertcat(phi, dm)), buf)
    samples = ca.reshape(buf_k, k + 3, n_c)
    Theta = ridge_window(samples[:k, :].T, samples[k:, :].T, lam, _prior(rep))
    b.set_next(buf, buf_k)
    return ca.reshape(Theta, 3 * k, 1)


ESTIMATOR_NAMES = registry.NAMES
"""Every estimator name (:data:`metacal.symbolic.registry.NAMES`)."""
NEEDS_MODEL = tuple(n for n in registry.NAMES if registry.needs(n, registry.REPRESENTATION))
"""The estimators that need a learned representation (from the registry)."""


def build_estimator_step(name: str, params: QuadParams, dt: float, track: str, *,
                         representation: Representation | None = None,
                         drag_model: ca.Function | None = None,
                         n_c: int = 10, form: str | None = None) -> EstimatorSpec:
    """Build the step Function of estimator ``name`` (see module docstring).

    representation: an object with ``phi`` (casadi Function z -> (k,)), ``history`` (M),
    ``signals`` and ``k`` (e.g. :class:`metacal.symbolic.representation.Representation`);
    drag_model: casadi Function x (13,) -> (3,) for ``vanilla-nn``; n_c: buffer length;
    form: "auxiliary" (velocity track, paper eq. 10) or "accelerometer" for the observers.
    """
    entry = registry.info(name)
    if entry.needs == registry.REPRESENTATION and representation is None:
        raise MetacalError(f"estimator {name!r} needs a representation (--model DIR)")
    if entry.needs == registry.DRAG_MODEL and drag_model is None:
        raise MetacalError(f"estimator {name!r} needs a learned drag model (--drag-model DIR)")
    if int(n_c) != n_c or n_c < 1:
        raise MetacalError(f"n_c must be a positive integer, got {n_c}")
    form = form or ("auxiliary" if track == "velocity" else "accelerometer")
    if form not in ("auxiliary", "accelerometer"):
        raise MetacalError(f"unknown observer form {form!r}")
    b = Builder(name, params, dt, track,
                 representation.k if entry.needs == registry.REPRESENTATION else None)
    b.n_c = int(n_c)
    zero = ca.DM.zeros(3)
    if name == "none":
        return b.build(zero)
    if name == "hold":
        return b.build(b.d_meas())
    if name == "mean-n":
        dm = b.d_meas()
        buf = b.state("mean_buffer", 3 * b.n_c, ca.DM.zeros(3 * b.n_c))
        count = b.state("mean_count", 1, ca.DM.zeros(1))
        # only samples with a measurement of their own enter the mean (as the laws' buffers)
        meas = b.measured()
        buf_k = ca.if_else(meas, window.push(buf, dm), buf)
        count_k = ca.if_else(meas, ca.fmin(count + 1, b.n_c), count)
        b.set_next(buf, buf_k)
        b.set_next(count, count_k)
        total = ca.sum2(ca.reshape(buf_k, 3, b.n_c))
        # before the first measurement: the (held) d_meas itself
        return b.build(ca.if_else(count_k > 0, total / ca.fmax(count_k, 1), dm))
    if name == "do":
        return b.build(_observer(b, zero, form=form))
    if name == "vanilla-nn":
        x_meas = ca.vertcat(b.sig("p"), b.sig("v"), b.sig("q"), b.sig("omega"))
        return b.build(_observer(b, drag_model(x_meas), form=form))
    if name == "l1":
        b.innovation_from = "velocity"          # the L1 law uses the velocity only
        a_s = b.param("a_s")
        alpha = b.param("lowpass_alpha")
        v, v_prev, q_prev = b.sig("v"), b.prev("v"), b.prev("q")
        v_hat = b.state("l1_v_hat", 3, v, ca.if_else(b.prev_ok, v_prev, v))
        sig = b.state("l1_sigma", 3, ca.DM.zeros(3))
        d_lp = b.state("l1_d", 3, ca.DM.zeros(3))
        # predictor over the last interval with the input then applied
        v_hat_k = v_hat + b.has_prev * dt * (b.a_nominal(q_prev, v_prev) + sig
                                             + a_s * (v_hat - v_prev))
        e = v_hat_k - v
        ea = ca.exp(a_s * dt)
        # -a_s e^{a_s h} / (e^{a_s h} - 1), whose limit at a_s = 0 is -1/h (no 0/0 at a
        # run-time gain of 0)
        denom = ea - 1
        gain = ca.if_else(denom == 0, -1.0 / dt,
                          -a_s * ea / ca.if_else(denom == 0, 1.0, denom))
        # no prediction error exists at the first sample or after a gap: sigma and d hold
        sig_k = ca.if_else(b.has_prev, _clip(gain * e), sig)
        d_k = ca.if_else(b.has_prev, _clip(d_lp + alpha * (sig_k - d_lp)), d_lp)
        for s, val in ((v_hat, v_hat_k), (sig, sig_k), (d_lp, d_k)):
            b.set_next(s, val)
        return b.build(d_k)
    # meta-* estimators
    phi = _phi_window(b, representation)
    # the label the base learner was trained with (module docstring)
    dm = (b.raw_d_meas() if getattr(representation, "raw_velocity_labels", False)
          else b.d_meas())
    form = "accelerometer" if track != "velocity" else form
    unshared = None
    if name != "meta-adapt" and form == "auxiliary":   # the FC observer restarts from it
        unshared = b.estimate_last = b.state("d_unshared", 3, ca.DM.zeros(3))
    if name in ("meta-adapt", "meta-adapt-fc"):
        theta = _cl_theta(b, representation, phi, dm)
        d_model = ca.mtimes(blockdiag_phi(phi), theta)
        d_hat = d_model if name == "meta-adapt" else _observer(b, d_model, form=form)
    else:
        theta = (_rls_theta if name == "meta-ls-fc" else _window_ls_theta)(
            b, representation, phi, dm)
        d_hat = _observer(b, ca.mtimes(blockdiag_phi(phi), theta), form=form)
    if unshared is not None:
        b.set_next(unshared, d_hat)
    # the measurement's share in the output (module docstring; none at share_noise = 0): a
    # Kalman filter of the model's residual, whose variance s is updated only where a fresh
    # velocity difference exists
    noise, alpha, phi, raw = (b.param(n) for n in registry.SHARE_BLOCKS)
    var = b.state("share_var", 3, noise * ca.DM.ones(3))
    e = b.state("share_e", 3, ca.DM.zeros(3))
    cov = b.state("share_p", 3, ca.DM.zeros(3))
    # no raw velocity difference exists at the first sample or after a gap, where the filtered
    # d_meas holds its last value: that one stands in
    r = ca.if_else(raw * b.has_prev > 0.5, b.raw_d_meas(), b.d_meas()) - d_hat
    e_pred = phi * e
    p_pred = phi * phi * cov + ca.fmax(var - noise, 0) * (1 - phi * phi)
    gain = ca.if_else(noise > 0, p_pred / (p_pred + noise + 1e-30), ca.DM.zeros(3))
    e_next = e_pred + gain * (r - e_pred)
    b.set_next(e, e_next)
    b.set_next(cov, p_pred - gain * p_pred)
    b.set_next(var, var + alpha * b.has_prev * (r * r - var))
    return b.build(d_hat + e_next)
