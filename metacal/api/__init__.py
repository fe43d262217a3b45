"""The Python API of metacal: everything the ``metacal`` commands call, usable without argparse.

The names re-exported by :mod:`metacal` (``metacal.vehicle``, ``metacal.estimator``,
``metacal.simulate``, :class:`SampleEstimator`, :data:`ESTIMATORS`) live here; importing this
package needs neither torch nor MuJoCo. The modules:

- :mod:`metacal.api.vehicles`: vehicles, gains files and the controller factory;
- :mod:`metacal.api.estimators`: :class:`SampleEstimator`, :func:`estimator`;
- :mod:`metacal.api.simulation`: :func:`simulate`, one closed-loop flight;
- :mod:`metacal.api.logs`: flight logs read, run through an estimator, scored;
- :mod:`metacal.api.progress`: progress lines on the ``metacal`` logger;
- :mod:`metacal.api.datagen`: the memory a data-generation run needs.

Conventions (``docs/conventions.md``): world frame ENU (z up), body frame FLU, quaternions
``[w, x, y, z]`` body->world, SI units. The disturbance ``d`` (m/s^2, world) is the
translational acceleration the nominal model ``v_dot = g + (T/m) R e3 + a_drag + d`` misses.

>>> import metacal
>>> quad = metacal.vehicle("paper")
>>> est = metacal.estimator("do", quad)
>>> est.step([0, 0, 1], [0, 0, 0], [1, 0, 0, 0], [0, 0, 0], accel=[0, 0, 9.81],
...          thrust=quad.mass * 9.81).shape
(3,)
"""

from __future__ import annotations

from metacal import MetacalError
from metacal.api.estimators import ESTIMATORS, SampleEstimator, estimator
from metacal.api.simulation import simulate
from metacal.api.vehicles import vehicle

__all__ = ["ESTIMATORS", "MetacalError", "SampleEstimator", "estimator", "simulate", "vehicle"]
