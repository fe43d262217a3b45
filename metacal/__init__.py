"""metacal: feedback-calibrated meta-adaptive disturbance estimation for quadrotors.

Subpackages (each a top-level folder of the repository):

- :mod:`metacal.symbolic` -- CasADi model, rotations, observers, certificates, codegen
- :mod:`metacal.training` -- datasets, encoder, meta-learner, export (only one using torch)
- :mod:`metacal.mpc` -- trackers (DFBC, MPC) taking the disturbance estimate
- :mod:`metacal.sim` -- trajectories, disturbances, sensors, batch simulator, benchmarks
"""

from importlib import metadata as _metadata

try:  # one source for the version: the installed package's metadata (pyproject.toml)
    __version__: str = _metadata.version("metacal")
except _metadata.PackageNotFoundError:  # a source tree on sys.path without an install
    __version__ = "0+unknown"


class MetacalError(ValueError):
    """Bad input or configuration; the CLI prints its message as one line and exits 2."""
