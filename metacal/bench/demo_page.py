"""The demo's report and the documentation page of its results, rendered from its results files.

``metacal demo --out DIR`` writes ``DIR/results.json`` (the summary: settings, wall time, the
machine's load, the models' digests, the MPC-against-DFBC comparison) beside
``DIR/{table1,push,reproduction}/results.json``. :func:`report_markdown` turns them into
``DIR/report.md``; :func:`publish` copies them into ``docs/data/demo/`` and the figures the
page shows into ``docs/img/demo/``, and writes ``docs/results.md`` from the copies, so that the
page can be checked against its data (:func:`stale`) without running the demo again.
"""

from __future__ import annotations

import hashlib
import json
import re
import shutil
from pathlib import Path

from metacal.bench import report
from metacal.bench.cells import delta_cell
from metacal.io import save_text

DATA = Path("data") / "demo"          # under the docs folder: the results files of the run
IMAGES = Path("img") / "demo"         # under the docs folder: the figures the page shows
PARTS = ("table1", "push", "reproduction")
_FIGURE = re.compile(r"!\[[^\]]*\]\(([^)\s]+)\)")


def artifact_digest(folder) -> str | None:
    """SHA-256 over a model artifact's files (``meta.json``, ``weights.npz``); None if absent."""
    if folder is None:
        return None
    h = hashlib.sha256()
    files = [Path(folder) / n for n in ("meta.json", "weights.npz")]
    if not all(f.is_file() for f in files):
        return None
    for f in files:                     # meta.json first, then the weights
        h.update(f.read_bytes())
    return h.hexdigest()


def load(folder: str | Path) -> tuple[dict, dict[str, dict | None]]:
    """The summary and the results of each part (None for a part the run did not make)."""
    folder = Path(folder)
    summary = json.loads((folder / "results.json").read_text(encoding="utf-8"))
    parts = {}
    for name in PARTS:
        path = folder / name / "results.json"
        parts[name] = (json.loads(path.read_text(encoding="utf-8"))
                       if name in summary.get("results", {}) and path.is_file() else None)
    return summary, parts


def controllers_markdown(res: dict | None, prefix: str = "") -> str:
    """The MPC-against-DFBC section from the comparison's record ('' when there is none)."""
    if not res:
        return ""
    import numpy as np

    rows = ["| controller | trk. RMSE (m), mean ± std | per seed |", "|---|---|---|"]
    for c, values in res["tracking_rmse"].items():
        v = np.asarray(values)
        sd = float(np.std(v, ddof=1)) if v.size > 1 else float("nan")
        rows.append(f"| {c} | {float(np.mean(v)):.4f} ± {sd:.4f} | "
                    + ", ".join(f"{x:.4f}" for x in v) + " |")
    seeds = res["seeds"]
    return (f"## MPC against DFBC\n\nThe {res['scenario']} with the {res['mismatch']} mismatch, "
            f"{res['track']} track, {res['duration']:g} s, seeds {seeds[0]}..{seeds[-1]}; both "
            f"controllers are fed the estimate of {res['estimator']} with the gains tuned above. "
            f"Paired difference MPC − DFBC: {delta_cell(res['paired_mpc_minus_dfbc'], 4)} m."
            f"\n\n" + "\n".join(rows) + f"\n\n![MPC against DFBC]({prefix}controllers.png)\n")


def learning_markdown(res: dict | None, prefix: str = "") -> str:
    """The learning-curve section ('' when the model had no training history)."""
    if not res:
        return ""
    base = ", ".join(f"{k.replace('_', '-')} {v:.4g}" for k, v in res["baselines_mse"].items())
    best = res.get("val_query_mse")
    best = f"{best:.4g} (m/s²)² at the best epoch ({res.get('best_epoch')})" if best else "–"
    return ("## Representation training\n\nLearning curve of the representation "
            f"'{res['representation']}': training loss and validation query MSE per epoch, "
            f"beside the validation MSE of the trivial predictors (hold the last label, mean of "
            f"the support). Validation query MSE {best}; trivial predictors: {base or '–'}.\n\n"
            f"![learning curve]({prefix}learning_curve.png)\n")


def body_markdown(summary: dict, parts: dict[str, dict | None], prefix: str = "") -> str:
    """The sections of the report: Table I, push-rod forces, reproduction, MPC, learning."""
    text = [report.table1_report(parts["table1"], prefix=f"{prefix}table1/"),
            report.push_report(parts["push"], prefix=f"{prefix}push/", seed_figure=True)]
    if parts.get("reproduction") is not None:
        text.append(report.table1_report(parts["reproduction"],
                                         prefix=f"{prefix}reproduction/").replace(
            "## Table I (ideal track)", "## Reproduction mode: Table I on the ideal track and "
            "the paper's gains"))
    text.append(controllers_markdown(summary.get("controllers"), prefix))
    text.append(learning_markdown(summary.get("learning_curve"), prefix))
    return "\n".join(t for t in text if t)


def _models_text(models: dict) -> str:
    def one(kind, key):
        digest = models.get(f"{key}_sha256")
        state = "loaded" if models.get(f"{key}_loaded") else "not available"
        where = "/".join(Path(str(models.get(key))).parts[-2:])
        return f"{kind} {where} ({state}{', sha256 ' + digest[:12] if digest else ''})"
    return f"{one('model', 'representation')}; {one('drag model', 'drag')}"


def report_markdown(summary: dict, table1: dict, push: dict, reproduction: dict | None) -> str:
    """``report.md`` of a demo run (paths relative to the run's folder)."""
    head = (f"# metacal demo report\n\nMode: {summary['mode']}; wall time "
            f"{summary['wall_time_s']:.0f} s. {_models_text(summary['models'])}. Paths are "
            f"relative to this report's directory; provenance (version, commit, dependencies) "
            f"in results.json.\n")
    parts = {"table1": table1, "push": push, "reproduction": reproduction}
    return head + "\n" + body_markdown(summary, parts)


def _machine_text(summary: dict) -> str:
    m = summary.get("machine") or {}
    before, after = m.get("load_average_before"), m.get("load_average_after")
    load = (f"; 1-minute load average {before[0]:g} at the start and {after[0]:g} at the end"
            if before and after else "")
    return f"{m.get('cpus', '?')} cores{load}"


def page_markdown(summary: dict, parts: dict[str, dict | None]) -> str:
    """``docs/results.md``: what was run, where and how long it took, then the report's
    sections with the figures under ``img/demo/``."""
    prov = summary.get("provenance") or {}
    commit = (prov.get("git_commit") or "unknown")[:10]
    dirty = " with uncommitted changes" if prov.get("git_dirty") else ""
    return (f"# Results of the last `make demo`\n\n"
            f"<!-- Generated by `metacal demo --docs docs` (what `make demo` runs) from the "
            f"results files in docs/{DATA.as_posix()}/; do not edit by hand. -->\n\n"
            f"These are the figures of one run of `metacal demo` in {summary['mode']} mode, on "
            f"commit {commit}{dirty}, {_models_text(summary['models'])}. It took "
            f"{summary['wall_time_s']:.0f} s of wall time on {_machine_text(summary)} (a load "
            f"above the core count means other jobs shared the cores and stretched the time). "
            f"The machine-readable numbers, the paired differences and the provenance are in "
            f"`docs/{DATA.as_posix()}/`; `metacal demo` writes the same into its `--out` folder "
            f"(`report.md`, `results.json`). The benchmarks are deterministic given their seeds: "
            f"a rerun of the same code and models gives the same numbers; only the times change "
            f"with the machine.\n\n" + body_markdown(summary, parts, f"{IMAGES.as_posix()}/"))


def publish(run_dir: str | Path, docs_dir: str | Path) -> Path:
    """Copy a demo run's results files and the figures its page shows into ``docs_dir`` and
    write ``docs_dir/results.md`` from the copies. Returns the page's path."""
    run_dir, docs_dir = Path(run_dir), Path(docs_dir)
    summary, parts = load(run_dir)
    data = docs_dir / DATA
    shutil.rmtree(data, ignore_errors=True)
    files = ["results.json"] + [f"{n}/results.json" for n, r in parts.items() if r is not None]
    for rel in files:
        (data / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(run_dir / rel, data / rel)
    page = page_markdown(*load(data))
    images = docs_dir / IMAGES
    shutil.rmtree(images, ignore_errors=True)
    for ref in _FIGURE.findall(page):
        rel = Path(ref).relative_to(IMAGES)
        (images / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(run_dir / rel, images / rel)
    save_text(docs_dir / "results.md", page)
    return docs_dir / "results.md"


def stale(docs_dir: str | Path, models: dict[str, Path], settings: dict) -> list[str]:
    """Why ``docs_dir/results.md`` does not show the current results (empty: it does): the
    page differs from the page its data renders to, a figure it shows is missing, the data
    came from other models than ``models`` (name -> artifact folder, by digest) or from other
    settings than ``settings``."""
    docs_dir = Path(docs_dir)
    summary, parts = load(docs_dir / DATA)
    page = page_markdown(summary, parts)
    why = []
    if (docs_dir / "results.md").read_text(encoding="utf-8") != page:
        why.append("docs/results.md differs from the page its data renders to")
    why += [f"figure {ref} is missing" for ref in _FIGURE.findall(page)
            if not (docs_dir / ref).is_file()]
    for key, folder in models.items():
        if summary["models"].get(f"{key}_sha256") != artifact_digest(folder):
            why.append(f"the data came from another {key} model than {folder}")
    if summary.get("settings") != json.loads(json.dumps(settings)):
        why.append(f"the data came from other demo settings ({summary.get('mode')} mode)")
    return why
