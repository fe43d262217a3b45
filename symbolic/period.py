"""The loop period owns the sample time of estimator gains.

:func:`check_period` refuses a :class:`~metacal.symbolic.gains.Gains` whose ``dt`` (s) differs
from the loop period; :func:`rederive_at_period` re-derives the discrete gains at another
period on purpose and re-runs the sample-time certificates there. Times in s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from metacal import MetacalError

if TYPE_CHECKING:
    from metacal.symbolic.gains import Gains


def _finite(name: str, value: object) -> float:
    from metacal.symbolic.gains import _finite as finite

    return finite(name, value)


def _same_period(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)


def check_period(gains: Gains, period: float, where: str = "the loop") -> None:
    """Refuse ``gains`` whose ``dt`` differs from the loop period ``period`` (s).

    The loop period owns the sample time: the discrete gains (``K = h L``,
    the low-pass and predictor constants) are derived at ``gains.dt``, so running them in a
    loop of another period is silently wrong. Raises :class:`MetacalError` naming both values.
    """
    period = _finite("loop period", period)
    if not _same_period(gains.dt, period):
        raise MetacalError(f"gains dt = {gains.dt:g} s differs from {where} period "
                           f"{period:g} s: set dt = {period:g} in the gains file, or re-derive "
                           f"the gains at that period on purpose")


@dataclass(frozen=True)
class Rederived:
    """Gains re-derived at another sample time (:func:`rederive_at_period`).

    ``gains``: the same continuous gains with ``dt = period``; ``certificate``: the
    observer's discrete-time certificate at the new period
    (:func:`metacal.symbolic.stability.certify_observer`); ``message``: one line saying so.
    """

    gains: Gains
    certificate: object
    message: str

    @property
    def changed(self) -> bool:
        """True when the period differed from the file's ``dt``."""
        return "re-derived" in self.message


def rederive_at_period(gains: Gains, period: float, *, gamma_dot_bar: float = 1.0,
                       where: str = "the loop", method: str | None = None,
                       k: int | None = None) -> Rederived:
    """Re-derive the discrete gains of ``gains`` at ``period`` (s) on purpose (e.g. a log
    recorded at another rate) and re-run the observer's sample-time certificate there.

    The continuous gains (``L`` 1/s, ``P``, ``a_s`` 1/s, ``cutoff`` rad/s, ...) are kept; only
    the sample time changes. Raises :class:`MetacalError` when the observer is not a
    certified contraction at the new period (``gamma_dot_bar`` m/s^3, the disturbance-rate
    bound of the certificate, only scales its ultimate bound) or, with ``method`` (and the
    basis size ``k`` for the concurrent-learning laws), when any sample-time certificate of
    that estimator (:func:`metacal.symbolic.registry.sample_time_certified`) fails there.
    The returned ``message`` states what was done, for the command to print.
    """
    from metacal.symbolic import stability as st  # stability imports this module

    period = _finite("loop period", period)
    if not period > 0:
        raise MetacalError(f"loop period must be positive, got {period}")
    new = gains.replace(dt=period)
    cert = st.certify_observer(new.observer, period, gamma_dot_bar=gamma_dot_bar)
    why = None if cert.certified else cert.limiting
    if why is None and method is not None:
        from metacal.symbolic import registry

        ok, reason = registry.sample_time_certified(method, new, k)
        why = None if ok else reason
    if why is not None:
        raise MetacalError(f"gains re-derived from dt = {gains.dt:g} s to {where} period "
                           f"{period:g} s are not certified there: {why}")
    if _same_period(gains.dt, period):
        msg = f"gains dt = {period:g} s matches {where} period"
    else:
        msg = (f"gains re-derived from dt = {gains.dt:g} s to {where} period {period:g} s; "
               f"observer sample-time certificate re-run: certified "
               f"(contraction {cert.contraction:.4g} per step)")
    return Rederived(new, cert, msg)
