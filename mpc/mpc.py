"""Public names of the RTI-NMPC tracker, gathered from the modules of :mod:`metacal.mpc`.

settings/types (:mod:`~metacal.mpc.settings`), optimal-control problem
(:mod:`~metacal.mpc.ocp`), QP transcription (:mod:`~metacal.mpc.transcription`), QP solvers
(:mod:`~metacal.mpc.qp`, :mod:`~metacal.mpc.condensing`), ipopt reference
(:mod:`~metacal.mpc.nlp`), real-time iteration (:mod:`~metacal.mpc.rti`), runner adapter
(:mod:`~metacal.mpc.batch`).
"""

from metacal.mpc.batch import BatchMPC, MPCCommand
from metacal.mpc.ocp import lqr_terminal_weight, reduced_indices
from metacal.mpc.rti import MPC
from metacal.mpc.settings import (
    NREF,
    NU,
    NX,
    QP_SOLVERS,
    STATUS_FALLBACK,
    STATUS_NAMES,
    STATUS_OK,
    STATUS_SHIFTED,
    HorizonReference,
    MPCResult,
    MPCSettings,
)

__all__ = ["BatchMPC", "MPCCommand", "MPC", "HorizonReference", "MPCResult", "MPCSettings",
           "NREF", "NU", "NX", "QP_SOLVERS", "STATUS_FALLBACK", "STATUS_NAMES", "STATUS_OK",
           "STATUS_SHIFTED", "lqr_terminal_weight", "reduced_indices"]
