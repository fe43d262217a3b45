"""Classic fourth-order Runge-Kutta step; every RK4 discretisation in the package calls it.

``rk4_step(f, x, u, dt, *args)`` returns ``x + dt/6 (k1 + 2 k2 + 2 k3 + k4)`` with
``k1 = f(x, u, *args)``, ``k2 = f(x + dt/2 k1, u, *args)``, ... : the input ``u`` and the
extra arguments are held constant over the step (zero-order hold). ``f`` may be a Python
callable on CasADi expressions or a ``casadi.Function``.
"""

from __future__ import annotations

from collections.abc import Callable

from metacal.symbolic.types import Expr


def rk4_step(f: Callable[..., Expr], x: Expr, u: Expr, dt: float, *args: Expr) -> Expr:
    """One RK4 step of ``dt`` s of ``x_dot = f(x, u, *args)`` with ``u`` and ``args`` held
    (module docstring); CasADi expressions or numpy arrays."""
    k1 = f(x, u, *args)
    k2 = f(x + 0.5 * dt * k1, u, *args)
    k3 = f(x + 0.5 * dt * k2, u, *args)
    k4 = f(x + dt * k3, u, *args)
    return x + (dt / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
