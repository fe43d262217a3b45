"""``metacal demo [--out DIR] [--quick]``: the main job on the shipped defaults.

Runs, with the shipped representation (``models/default``) and drag model (``models/drag``):

1. ``table1`` on the IMU track (tuned gains, :mod:`metacal.bench.table1`) ->
   ``DIR/table1/``;
2. ``push`` (synthetic push-rod profiles, tuned gains, :mod:`metacal.bench.push`) ->
   ``DIR/push/``;
3. (full mode only) the reproduction: ``table1`` on the ideal track, the paper's gains and the
   paper's single 7.5 s period, beside docs/paper.md section 7 -> ``DIR/reproduction/``;

then writes ``DIR/report.md`` (tables, figures, goal check, protocol) and prints the table.
A missing or corrupt model is refused before anything runs (exit 2, naming the methods).

Settings: full -- table1 10 seeds, 22.5 s; push 10 seeds, 42 s; 2 tuning seeds, full grids.
``--quick`` -- table1 3 seeds, 7.5 s; push 2 seeds, 21 s; 1 tuning seed, coarse grids.
"""

from __future__ import annotations

from pathlib import Path

from metacal import MetacalError
from metacal.bench.demo import run_demo
from metacal.cli.common import add_out_flags, final_out, saves_config


def add_arguments(p) -> None:
    add_out_flags(p, "results/demo")
    p.add_argument("--quick", action="store_true",
                   help="fewer seeds, shorter runs (default: the full demo; see docs/results.md "
                        "for the time each took)")
    p.add_argument("--model", type=Path, default=None, help="representation (default: shipped)")
    p.add_argument("--drag-model", type=Path, default=None,
                   help="drag model of vanilla-nn (default: shipped)")
    p.add_argument("--docs", type=Path, default=None, metavar="DOCS_DIR",
                   help="also publish the results as DOCS_DIR/results.md with its data and "
                        "figures (what `make demo` does with docs/; default: none)")


@saves_config()
def run(args) -> int:
    from metacal.bench import demo_page, report

    if args.docs is not None and not (args.docs / "index.md").is_file():
        raise MetacalError(f"--docs {args.docs}: not a documentation folder (no index.md)")
    res = run_demo(args.out, args.quick, args.model, args.drag_model)
    print()
    print(report.table1_markdown(res["table1"]))
    print(report.push_markdown(res["push"]))
    print(f"report -> {final_out(args) / 'report.md'} ({res['wall_time_s']:.0f} s)")
    if args.docs is not None:
        print(f"page -> {demo_page.publish(args.out, args.docs)}")
    return 0
