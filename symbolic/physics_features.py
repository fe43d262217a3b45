"""Physics features of the representation: rotor-plane velocity and thrust (CasADi).

Besides the learned tanh features and the linear block, a representation can carry features
that follow the physics of a multirotor in moving air (``physics`` in ``meta.json``'s
architecture). Body drag in the rotor plane and the rotor H-force act on the velocity
component in the rotor plane, the H-force in proportion to the collective thrust; for a
symmetric vehicle both depend on the attitude only through the thrust axis ``b3``, which the
thrust acceleration gives (``thrust_acc = (T/m) b3``, world frame). From the newest sample of
the window (velocity ``v`` and thrust acceleration ``a``, both world ENU)::

    |a|_s = sqrt(a.a + 1)                         (m/s^2; softened: finite in free fall)
    b3 = a / |a|_s
    v_perp = v - (b3.v) b3                        (m/s; the rotor-plane velocity)

the groups are (in this order when several are chosen)

    ``drag``    v_perp                       3 features (x, y, z)
    ``rotor``   |a|_s v_perp / g             3 features
    ``thrust``  |a|_s / g                    1 feature

and the features are the group values normalized by the training data's mean and standard
deviation (``p_mean``, ``p_std`` in ``weights.npz``), like the network's input. Since
``d = Phi theta`` is linear in them, they extrapolate to air speeds beyond the training
range, and the adapted ``theta`` carries what the window cannot show: the wind (through the
H-force of the thrust, ``k_r |a| v_perp(w)``, which ``thrust`` and the constant express) and
the vehicle's drag coefficients. They need the signals ``v`` and ``thrust_acc`` in the window.

The torch twin is :class:`metacal.training.meta.MLP`; the training's export check compares
the two on validation windows.
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca

from metacal import MetacalError

G0 = 9.80665
PHYSICS_GROUPS: dict[str, int] = {"drag": 3, "rotor": 3, "thrust": 1}
"""Physics feature groups and their number of features (module docstring), in basis order."""
SOFTENING = 1.0
"""(m/s^2)^2 added under the square root of ``|a|`` (module docstring)."""


def check_groups(groups: Sequence[str]) -> tuple[str, ...]:
    """The groups in basis order; unknown or repeated names are a one-line error."""
    groups = tuple(groups)
    bad = [g for g in groups if g not in PHYSICS_GROUPS]
    if bad or len(set(groups)) != len(groups):
        raise MetacalError(f"physics features {list(groups)}: choose distinct groups from "
                           f"{', '.join(PHYSICS_GROUPS)}")
    return tuple(g for g in PHYSICS_GROUPS if g in groups)


def n_physics(groups: Sequence[str]) -> int:
    """Number of physics features of ``groups``."""
    return sum(PHYSICS_GROUPS[g] for g in check_groups(groups))


def physics_raw(v: ca.MX, a: ca.MX, groups: Sequence[str]) -> ca.MX:
    """The unnormalized group values (module docstring) of one sample: (n_physics,)."""
    norm = ca.sqrt(ca.dot(a, a) + SOFTENING)
    b3 = a / norm
    perp = v - ca.dot(b3, v) * b3
    values = {"drag": perp, "rotor": norm * perp / G0, "thrust": norm / G0}
    return ca.vertcat(*[values[g] for g in check_groups(groups)])
