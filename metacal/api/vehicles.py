"""Vehicles, gains files and controllers by name: the one factory of each for the API, the
commands and the benchmarks."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from metacal import MetacalError
from metacal.symbolic.gains import Gains
from metacal.symbolic.params import PRESETS, QuadParams, preset

if TYPE_CHECKING:
    from metacal.mpc.dfbc import DFBC
    from metacal.mpc.mpc import BatchMPC
    from metacal.sim.runner import RunConfig
    from metacal.sim.trajectories import Trajectory

CONTROLLERS = ("dfbc", "mpc")
"""The controller names :func:`controller` accepts."""


def vehicle(spec: str | Path | QuadParams = "paper") -> QuadParams:
    """A vehicle: a preset name (``"paper"``, ``"crazyflie"``) or a vehicle TOML file (see
    ``docs/formats.md``). Mass in kg, inertia kg m^2 (body FLU), thrust limits N per rotor."""
    if isinstance(spec, QuadParams):
        return spec
    if str(spec) in PRESETS:
        return preset(str(spec))
    path = Path(spec)
    if path.suffix != ".toml":
        raise MetacalError(f"vehicle must be a preset ({', '.join(PRESETS)}) or a .toml file, "
                           f"got {str(spec)!r}")
    return QuadParams.load_toml(path)


def gains(spec: Gains | str | Path | None, period: float | None = None) -> Gains | None:
    """Estimator gains: a :class:`Gains`, a gains TOML file, or None (the built-in defaults,
    returned as None). With ``period`` (the loop period, s) gains whose ``dt`` differs are
    refused (:func:`metacal.symbolic.gains.check_period`)."""
    if spec is None:
        return None
    g = spec if isinstance(spec, Gains) else Gains.load_toml(spec)
    if period is not None:
        from metacal.symbolic.gains import check_period

        check_period(g, period)
    return g


def model_gains(method: str, track: str, model_dir: str | Path | None) -> Path | None:
    """The gains file the representation ``model_dir`` (default: the shipped default model)
    carries for ``method`` on ``track`` (``<model>/gains/<track>/<method>.toml``, tuned for
    that model), or None when it carries none or ``method`` needs no representation."""
    from metacal.symbolic import registry

    if not registry.needs(method, registry.REPRESENTATION):
        return None
    from metacal.symbolic.representation import carried_gains

    return carried_gains(model_dir, method, track)


def estimator_gains(method: str, track: str, spec: Gains | str | Path | None,
                    model_dir: str | Path | None = None) -> tuple[Gains | None, str]:
    """The gains ``method`` runs with on ``track`` and where they come from: ``spec`` (a
    :class:`Gains` or a gains TOML) when given; else the gains the representation carries for
    the method and track (:func:`model_gains`); else None, the built-in defaults. Returns
    (gains or None, the source: the file, ``given`` or ``defaults``)."""
    if spec is not None:
        return gains(spec), "given" if isinstance(spec, Gains) else str(spec)
    path = model_gains(method, track, model_dir)
    if path is not None:
        return gains(path), f"{path} (the model's own)"
    return None, "defaults"


def certified_gains(method: str, track: str, spec: Gains | str | Path | None,
                    model_dir: str | Path | None = None) -> tuple[Gains | None, str]:
    """:func:`estimator_gains`, after the sample-time certificates of ``method`` for the
    model's basis size passed at the gains' own ``dt`` (:func:`require_certified`)."""
    g, source = estimator_gains(method, track, spec, model_dir)
    require_certified(method, g, basis_size(method, model_dir))
    return g, source


def controller(name: str, params: QuadParams, cfg: RunConfig,
               trajectory: Trajectory | None = None) -> DFBC | BatchMPC:
    """The controller ``name`` (:data:`CONTROLLERS`) for ``params`` at the loop periods of
    ``cfg``: ``dfbc``, or ``mpc`` (RTI-NMPC on ``trajectory`` with the DFBC as hot-standby
    fallback, :mod:`metacal.mpc.mpc`)."""
    from metacal.mpc.dfbc import DFBC

    if name == "dfbc":
        return DFBC(params, cfg.dt_inner)
    if name == "mpc":
        from metacal.mpc.mpc import BatchMPC

        return BatchMPC(params, trajectory=trajectory, fallback=DFBC(params, cfg.dt_inner))
    raise MetacalError(f"unknown controller {name!r}; choose from {', '.join(CONTROLLERS)}")


def basis_size(method: str, model_dir: str | Path | None) -> int | None:
    """The representation's k for the methods that need one (their certificates need it);
    None for the others."""
    from metacal.symbolic import registry

    if not registry.needs(method, registry.REPRESENTATION):
        return None
    from metacal.symbolic import representation as rp

    return rp.load_representation(model_dir or rp.default_model_dir()).k


def require_certified(method: str, gains: Gains | None, k: int | None, where: str = "") -> None:
    """A one-line error when ``gains`` (or the defaults) fail a sample-time certificate of
    estimator ``method`` at their own ``dt`` (:func:`metacal.symbolic.registry.
    sample_time_certified`, ``k`` the representation's basis size): e.g. the default
    adaptive gain ``P = 1`` with a basis of 13 features, whose concurrent-learning step
    overshoots and diverges in closed loop."""
    from metacal.symbolic import registry
    from metacal.symbolic.gains import DEFAULT_GAINS

    g = gains or DEFAULT_GAINS
    ok, why = registry.sample_time_certified(method, g, k)
    if not ok:
        which = "the default gains" if gains is None else "these gains"
        raise MetacalError(f"{where}{method}: {which} are not certified at dt = {g.dt:g} s"
                           + (f" for a basis of k = {k}" if k is not None else "")
                           + f" ({why}); tune gains for it (`metacal tune`) and pass them")
