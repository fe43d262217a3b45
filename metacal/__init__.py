"""metacal: feedback-calibrated meta-adaptive disturbance estimation for quadrotors.

Subpackages (each a top-level folder of the repository):

- :mod:`metacal.symbolic` -- CasADi model, rotations, observers, certificates, codegen
- :mod:`metacal.training` -- datasets, encoder, meta-learner, export (only one using torch)
- :mod:`metacal.mpc` -- trackers (DFBC, MPC) taking the disturbance estimate
- :mod:`metacal.sim` -- trajectories, disturbances, sensors, batch simulator, benchmarks
"""

__version__ = "0.1.0"


class MetacalError(ValueError):
    """Bad input or configuration; the CLI prints its message as one line and exits 2."""
