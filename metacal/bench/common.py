"""Shared pieces of the estimator benchmarks (``table1``, ``push``): the method list, loading
the learned models once, building estimators, tuning or paper gains, summary statistics.

Seeds (docs/protocol.md): evaluation seeds are ``0 .. K-1``; tuning seeds start at
:data:`TUNING_SEED0`, so the two sets never overlap.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from metacal import MetacalError
from metacal.api.progress import progress
from metacal.bench import tuning
from metacal.bench.provenance import relative_path
from metacal.symbolic import registry
from metacal.symbolic.estimators import Estimator
from metacal.symbolic.gains import DEFAULT_GAINS, Gains

METHODS = registry.BENCHMARK_METHODS
TUNING_SEED0 = 10_000
GAINS_SOURCES = ("tuned", "paper")
UNAVAILABLE = "model not available"


def summary(values) -> dict:
    """mean and spread (sample std, ddof = 1; 0 for one value) of finite values."""
    v = np.asarray(values, dtype=float)
    if v.size == 0 or not np.all(np.isfinite(v)):
        return {"mean": None, "std": None}
    return {"mean": float(np.mean(v)), "std": float(np.std(v, ddof=1)) if v.size > 1 else 0.0}


@dataclass
class Models:
    """The learned artifacts the model-based methods need, loaded once; ``errors`` says why a
    model is missing or unreadable (the methods that need it are then reported as not
    available by the library functions, and refused by the commands: :meth:`require`)."""

    params: object = None
    representation: object = None
    drag_model: object = None
    model_dir: str | None = None
    drag_dir: str | None = None
    errors: dict = field(default_factory=dict)

    @staticmethod
    def load(params, model_dir=None, drag_dir=None) -> Models:
        """Load the representation ``model_dir`` and the drag model ``drag_dir`` (defaults:
        the shipped models); a missing or corrupt artifact is recorded in ``errors``."""
        from metacal.symbolic import representation as rp

        m = Models(params)
        md = Path(model_dir) if model_dir else Path(rp.default_model_dir())
        dd = Path(drag_dir) if drag_dir else Path(rp.default_drag_dir())
        m.model_dir, m.drag_dir = str(md), str(dd)
        try:
            m.representation = rp.load_representation(md)
        except (MetacalError, OSError) as exc:
            m.errors["representation"] = f"{md}: {exc}"
        try:
            m.drag_model = rp.load_drag_model(dd)
        except (MetacalError, OSError) as exc:
            m.errors["drag"] = f"{dd}: {exc}"
        return m

    def require(self, methods) -> None:
        """Refuse (:class:`MetacalError`, one line naming them) methods that cannot run."""
        bad = [(m, self.missing(m)) for m in methods if self.missing(m)]
        if bad:
            names = ", ".join(m for m, _ in bad)
            raise MetacalError(f"cannot run {names}: {bad[0][1]} (give --model / --drag-model, "
                               f"or leave the method out with --methods)")

    def missing(self, method: str) -> str | None:
        """Why ``method`` cannot run (None when it can)."""
        if registry.needs(method, registry.REPRESENTATION) and self.representation is None:
            return self.errors.get("representation", UNAVAILABLE)
        if registry.needs(method, registry.DRAG_MODEL) and self.drag_model is None:
            return self.errors.get("drag", UNAVAILABLE)
        return None

    def make_estimator(self, method: str, gains: Gains, track: str) -> Estimator:
        need = registry.info(method).needs
        return Estimator(method, self.params, gains, track,
                         representation=self.representation
                         if need == registry.REPRESENTATION else None,
                         drag_model=self.drag_model if need == registry.DRAG_MODEL else None)

    def describe(self, out: str | Path) -> dict:
        """The models of a result, for its ``results.json`` in directory ``out``: artifact
        paths relative to ``out``, what loaded, why not."""
        rep = self.representation
        return {"model_dir": relative_path(self.model_dir, out),
                "drag_dir": relative_path(self.drag_dir, out),
                "representation": None if rep is None else
                {"k": rep.k, "history": rep.history, "signals": list(rep.signals)},
                "drag_model": self.drag_model is not None, "errors": self.errors}


def select_gains(method: str, models: Models, track: str, run_batch, *, source: str,
                 scenario: str, seeds, grid: str, log=None,
                 score: str = "estimation") -> tuple[Gains, dict]:
    """Tuned (module :mod:`metacal.bench.tuning`, tuning ``score``) or paper gains for
    ``method``; returns the gains and a record for results.json."""
    log = log or progress
    if source not in GAINS_SOURCES:
        raise MetacalError(f"unknown gains source {source!r}; choose from {GAINS_SOURCES}")
    if source == "paper":
        vals, g = tuning.paper_gains(method, scenario, DEFAULT_GAINS)
        return g, {"source": "paper (docs/paper.md section 4)", "values": vals}
    t0 = time.perf_counter()
    rep = getattr(models, "representation", None)
    make = (lambda m, g: models.make_estimator(m, g, track))
    k = rep.k if rep is not None else None
    if grid == "full":          # the full grid, then past its edges (tuning.tune_refined)
        res = tuning.tune_refined(method, make, run_batch, seeds, DEFAULT_GAINS, k=k,
                                  score=score, start="full")
    else:                       # the quick coarse grid (demo --quick)
        res = tuning.tune(method, make, run_batch, seeds, DEFAULT_GAINS, grid, k=k,
                          score=score)
    n = len(res.table)
    if n > 1:
        note = res.stop_note()
        where = f" [{note}]" if note else ""
        log(f"  tuned {method:14s} {n:3d} candidates in {time.perf_counter() - t0:5.1f} s: "
            f"{res.best_values} (score {res.best_score:.3f}){where}")
    source = "tuned (full grid, refined past its edges)" if grid == "full" else \
        f"tuned ({grid} grid)"
    return res.best, {"source": source, "values": res.best_values,
                      "at_grid_edge": list(res.at_edge), "bounds_reached": dict(res.bounds),
                      "tuning": res.to_dict()}


def method_setup(method: str, models: Models, track: str, runner, *, source: str,
                 scenario: str, seeds, grid: str, log=None,
                 score: str = "estimation") -> tuple | None:
    """The start of one method's benchmark: ``None`` when it cannot run (logged; the caller
    records :data:`UNAVAILABLE` with ``models.missing(method)``), else
    ``(gains, record, estimator)`` with the tuned or paper gains (:func:`select_gains`)."""
    log = log or progress
    if models.missing(method):
        log(f"  {method:14s} {UNAVAILABLE}")
        return None
    gains, record = select_gains(method, models, track, runner, source=source,
                                 scenario=scenario, seeds=seeds, grid=grid, log=log,
                                 score=score)
    return gains, record, models.make_estimator(method, gains, track)


def save_gains(out: Path, method: str, gains: Gains) -> str:
    path = out / "gains" / f"{method}.toml"
    gains.save_toml(path)   # atomic; creates the directory (one-line error under a file)
    return str(path.relative_to(out))


def gains_entry(out: Path, method: str, gains: Gains, record: dict) -> dict:
    """The ``gains`` entry of a method's row in results.json: the saved file, the source,
    the values and, for a tuned record, where the search stopped (``at_grid_edge``,
    ``bounds_reached``; :func:`select_gains`)."""
    entry = {"file": save_gains(out, method, gains), "source": record["source"],
             "values": record["values"]}
    for key in ("at_grid_edge", "bounds_reached"):
        if key in record:
            entry[key] = record[key]
    return entry


def parse_methods(text: str | None) -> tuple:
    """Method names from a comma-separated list (empty or None: :data:`METHODS`); an unknown
    name is a one-line error."""
    from metacal.config import names_from_list

    if not text:
        return METHODS
    return tuple(names_from_list(text, registry.NAMES, "method"))


def representation_fit(rep, log, b: int = 0) -> dict:
    """Oracle diagnostic: how well can ``d = Phi(z) theta`` with ONE theta per run explain the
    true disturbance of rollout ``b`` of ``log``? Least squares of ``d_true`` on the features
    of the measured windows (built as the estimators build them: filled with the first
    sample, newest last; ``d_meas_prev`` from ``d_true``), per axis; compared with a
    reference basis ``[v, 1]`` (linear in velocity plus a constant). Residual RMSE in m/s^2
    (per-axis RMSE). Uses the truth, so it is a diagnostic of the representation, not an
    estimator."""
    from metacal.symbolic import window

    fl = log.flight_log(b)
    if "d_meas_prev" in rep.signals and "d_meas_prev" not in fl:
        # the ideal measurement of the previous sample (the diagnostic uses the truth)
        fl["d_meas_prev"] = np.concatenate([fl["d_true"][:1], fl["d_true"][:-1]])
    s = rep.sample(fl)                                   # (T, signal_dim)
    z = window.fill(s[0], rep.window_length)
    Z = []
    for k in range(s.shape[0]):
        z = window.push(z, s[k])
        Z.append(z)
    phi = rep.features(np.stack(Z))
    d = fl["d_true"]

    def resid(F):
        th, *_ = np.linalg.lstsq(F, d, rcond=None)
        return float(np.sqrt(np.mean((d - F @ th) ** 2)))

    ones = np.ones((d.shape[0], 1))
    return {"phi_residual_rmse": resid(phi),
            "phi_plus_constant_residual_rmse": resid(np.hstack([phi, ones])),
            "reference_v_constant_residual_rmse": resid(np.hstack([fl["v"], ones])),
            "d_true_rms": float(np.sqrt(np.mean(d**2))),
            "note": "one least-squares theta per run on the true disturbance (oracle)"}


def check_batch_sizes(seeds: int, tuning_seeds: int, duration: float) -> None:
    """Refuse (one line, :func:`metacal.io.check_allocation`) evaluation or tuning seed counts
    whose batch logs of ``duration`` s would not fit in memory."""
    from metacal.io import check_allocation
    from metacal.sim.runner import RunConfig, log_bytes

    n_steps = RunConfig(duration=duration).n_steps
    for flag, count in (("--seeds", seeds), ("--tuning-seeds", tuning_seeds)):
        check_allocation(log_bytes(count, n_steps), f"{flag} {count}: the batch of "
                         f"{count} rollouts x {n_steps} steps")
