"""metacal: feedback-calibrated meta-adaptive disturbance estimation for quadrotors.

The Python API (imported on first use, so ``import metacal`` stays light and never imports
torch or mujoco):

- :func:`vehicle` -- a vehicle from a preset name or a TOML file
- :func:`estimator` -- a disturbance estimator by name (the shipped model or a model dir),
  stepped one sample at a time with plain arrays (:class:`SampleEstimator`)
- :func:`simulate` -- one closed-loop flight of a named scenario
- :data:`ESTIMATORS` -- the estimator names; :class:`MetacalError` -- bad input

Quick start (world ENU, body FLU, quaternions wxyz body->world, SI units)::

    import metacal
    quad = metacal.vehicle("paper")
    est = metacal.estimator("meta-adapt-fc", quad)           # the shipped model
    d_hat = est.step(p=[0, 0, 1], v=[0, 0, 0], q=[1, 0, 0, 0], omega=[0, 0, 0],
                     accel=[0, 0, 9.81], thrust=quad.mass * 9.81)   # (3,) m/s^2, world

Subpackages (each a top-level folder of the repository):

- :mod:`metacal.symbolic` -- CasADi model, rotations, observers, certificates, codegen
- :mod:`metacal.training` -- datasets, encoder, meta-learner, export (only one using torch)
- :mod:`metacal.mpc` -- trackers (DFBC, MPC) taking the disturbance estimate
- :mod:`metacal.sim` -- trajectories, disturbances, sensors, batch simulator, metrics, plots
"""

from importlib import import_module as _import_module
from importlib import metadata as _metadata

try:  # one source for the version: the installed package's metadata (pyproject.toml)
    __version__: str = _metadata.version("metacal")
except _metadata.PackageNotFoundError:  # a source tree on sys.path without an install
    __version__ = "0+unknown"


class MetacalError(ValueError):
    """Bad input or configuration; the CLI prints its message as one line and exits 2."""


# public name -> module that defines it (imported by name on first use)
_LAZY = {
    "vehicle": "metacal.api",
    "estimator": "metacal.api",
    "simulate": "metacal.api",
    "SampleEstimator": "metacal.api",
    "ESTIMATORS": "metacal.api",
}

__all__ = ["ESTIMATORS", "MetacalError", "SampleEstimator", "__version__", "estimator",
           "simulate", "vehicle"]


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(_import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'metacal' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
