"""``metacal demo [--out DIR] [--quick]``: the main job on the shipped defaults.

Runs, with the shipped representation (``models/default``) and drag model (``models/drag``):

1. ``table1`` on the IMU track (tuned gains, :mod:`metacal.bench.table1`) ->
   ``DIR/table1/``;
2. ``push`` (synthetic push-rod profiles, tuned gains, :mod:`metacal.bench.push`) ->
   ``DIR/push/``;
3. (full mode only) the reproduction: ``table1`` with ideal sensing, the paper's gains and the
   paper's single 7.5 s period, beside REFERENCE.md section 7 -> ``DIR/reproduction/``;

then writes ``DIR/report.md`` (tables, figures, goal check, protocol) and prints the table.

Settings: full -- table1 10 seeds, 22.5 s; push 10 seeds, 42 s; 2 tuning seeds, full grids.
``--quick`` -- table1 3 seeds, 7.5 s; push 2 seeds, 21 s; 1 tuning seed, coarse grids.
"""

from __future__ import annotations

import time
from pathlib import Path

from metacal.io import save_text

FULL = {"table1": {"seeds": 10, "tuning_seeds": 2, "duration": 22.5, "grid": "full"},
        "push": {"seeds": 10, "tuning_seeds": 2, "duration": 42.0, "grid": "full"},
        "reproduction": {"seeds": 1, "duration": 7.5}}   # ideal sensing: deterministic
QUICK = {"table1": {"seeds": 3, "tuning_seeds": 1, "duration": 7.5, "grid": "coarse"},
         "push": {"seeds": 2, "tuning_seeds": 1, "duration": 21.0, "grid": "coarse"},
         "reproduction": None}


def add_arguments(p) -> None:
    p.add_argument("--out", type=Path, default=Path("results/demo"))
    p.add_argument("--quick", action="store_true", help="fewer seeds, shorter runs (< 1 min)")
    p.add_argument("--model", type=Path, default=None, help="representation (default: shipped)")
    p.add_argument("--drag-model", type=Path, default=None)


def run_demo(out: Path, quick: bool = False, model_dir=None, drag_dir=None, log=print) -> dict:
    from metacal.bench import common, report
    from metacal.bench.push import run_push
    from metacal.bench.table1 import run_table1
    from metacal.symbolic.params import preset

    out = Path(out)
    t0 = time.perf_counter()
    params = preset("paper")
    models = common.Models.load(params, model_dir, drag_dir)
    for kind, err in models.errors.items():
        log(f"demo: {kind} model not available ({err})")
    s = QUICK if quick else FULL
    t1 = run_table1(params, sensing="imu", models=models, out=out / "table1", log=log,
                    **s["table1"])
    pu = run_push(params, sensing="imu", models=models, out=out / "push", log=log, **s["push"])
    rep = None
    if s["reproduction"]:
        rep = run_table1(params, sensing="ideal", gains_source="paper", models=models,
                         out=out / "reproduction", log=log, **s["reproduction"])
    wall = time.perf_counter() - t0
    text = ["# metacal demo report\n",
            f"Mode: {'quick' if quick else 'full'}; wall time {wall:.0f} s. Model: "
            f"{models.model_dir or 'none'} "
            f"({'loaded' if models.representation is not None else 'not available'}); "
            f"drag model {'loaded' if models.drag_model is not None else 'not available'}.\n",
            report.table1_report(t1, prefix="table1/"),
            report.push_report(pu, prefix="push/")]
    if rep is not None:
        text.append(report.table1_report(rep, prefix="reproduction/").replace(
            "## Table I (ideal sensing)", "## Reproduction mode: Table I with ideal sensing and "
            "the paper's gains"))
    save_text(out / "report.md", "\n".join(text))
    return {"table1": t1, "push": pu, "reproduction": rep, "wall_time_s": wall}


def run(args) -> int:
    from metacal.bench import report
    from metacal.io import check_output_dir
    from metacal.symbolic import representation as rp

    check_output_dir(args.out)
    # an explicitly named model must load (one-line error), not silently fall back
    if args.model is not None:
        rp.load_representation(args.model)
    if args.drag_model is not None:
        rp.load_drag_model(args.drag_model)

    res = run_demo(args.out, args.quick, args.model, args.drag_model)
    print()
    print(report.table1_markdown(res["table1"]))
    print(report.push_markdown(res["push"]))
    print(f"report -> {args.out / 'report.md'} ({res['wall_time_s']:.0f} s)")
    return 0
