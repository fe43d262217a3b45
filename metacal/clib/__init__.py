"""The standalone C library (what ``metacal codegen`` writes): the estimator (with the
representation inlined) and the DFBC for an embedded target.

Writes, into a directory built complete and swapped in atomically
(:func:`metacal.io.atomic_dir`):

- ``metacal_gen.c`` / ``metacal_gen.h``: CasADi-generated, no heap (every function works on
  caller-provided work arrays whose sizes the ``*_work`` functions report), plus the
  hand-written input guard ``<prefix>step_checked`` appended at the end;
- ``metacal_config.h``: the estimator's initial state, its parameter vector built from the
  gains, and the sizes, as ``static const`` arrays / macros (all prefixed);
- ``example_main.c``: a loop that calls the checked estimator with static buffers.

``precision="single"`` writes the same library with ``casadi_real`` = ``float`` (and
``casadi_int`` = ``int``): float literals and single-precision math functions throughout
(:func:`metacal.symbolic.codegen.single_precision`), so it compiles without one implicit
float-to-double promotion (``-Wdouble-promotion``) for an FPU that only has single precision
(Cortex-M4F/M7). :func:`build_shared` compiles a written library with the host compiler and
:class:`CFunction` calls one of its entry points from Python (double or float buffers), which
is how the single build is tested against the double build in a closed loop.

Every exported symbol starts with the library prefix (default ``metacal_<estimator>_``, e.g.
``metacal_meta_adapt_fc_``), so libraries of different estimators link into one program:

- ``<prefix>step(state, y, u_prev, params, valid) -> (state_next, d_hat)`` -- the raw step
  (see :mod:`metacal.symbolic.observers` for the layouts);
- ``<prefix>step_checked`` -- the same call; it first checks its inputs and treats a sample
  with any non-finite or physically impossible entry (beyond :data:`INPUT_LIMITS`; rotor
  thrust beyond ``10 thrust_max``), or a non-finite ``valid``, as missing (``valid = 0``: the
  state is held and the last estimate returned), so one bad sample cannot corrupt the state.
  ``accel`` is checked only on the IMU track (the velocity track ignores it);
- ``<prefix>dfbc_outer`` and ``<prefix>dfbc_inner`` (see :mod:`metacal.mpc.dfbc`).

The sources compile without warnings under ``gcc -Wall -Wextra -Werror -std=c99``.
"""

from metacal.clib.build import CFunction, build_shared
from metacal.clib.cortex import CORTEX_M_TARGETS, cortex_m_report, cross_tool
from metacal.clib.generate import INPUT_LIMITS, default_prefix, generate

__all__ = ["CORTEX_M_TARGETS", "INPUT_LIMITS", "CFunction", "build_shared", "cortex_m_report",
           "cross_tool", "default_prefix", "generate"]
