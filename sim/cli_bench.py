"""``metacal bench TARGET``: dispatches to ``metacal.sim.benchmarks.<target>``."""

from __future__ import annotations

import importlib

# target -> module under metacal.sim.benchmarks (imported lazily)
TARGETS: dict[str, str] = {
    "sim": "metacal.sim.benchmarks.sim",
    "estimators": "metacal.sim.benchmarks.estimators",
    "mpc": "metacal.sim.benchmarks.mpc",
    "table1": "metacal.sim.benchmarks.table1",
    "push": "metacal.sim.benchmarks.push",
    "datagen": "metacal.sim.benchmarks.datagen",
    "train": "metacal.sim.benchmarks.train",
}


def add_arguments(parser) -> None:
    sub = parser.add_subparsers(dest="target", metavar="TARGET", parser_class=type(parser))
    sub.required = True
    for name, module in TARGETS.items():
        p = sub.add_parser(name, help=f"benchmark: {name}")
        p.set_defaults(_bench_module=module)
        importlib.import_module(module).add_arguments(p)


def run(args) -> int:
    return int(importlib.import_module(args._bench_module).run(args) or 0)
