"""``metacal bench TARGET``: each target is a module of :mod:`metacal.cli.bench` (its flags,
``add_arguments(parser)`` and ``run(args)``) calling the benchmark function of the module of
the same name in :mod:`metacal.bench`; imported only when it runs. A new target is one line
here, one flags module here and one benchmark module in :mod:`metacal.bench`."""

from __future__ import annotations

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "sim": ("metacal.cli.bench.sim", "simulator speed and the DFBC lemniscate figures"),
    "estimators": ("metacal.cli.bench.estimators", "cost of one estimator step"),
    "mpc": ("metacal.cli.bench.mpc", "MPC step time and tracking against ipopt"),
    "table1": ("metacal.cli.bench.table1", "the paper's Table I (lemniscate, mismatch)"),
    "push": ("metacal.cli.bench.push", "push-rod force estimation at hover"),
    "datagen": ("metacal.cli.bench.datagen", "data-generation speed"),
    "train": ("metacal.cli.bench.train", "training ablation (M, N) and Fig. 2"),
    "scenarios": ("metacal.cli.bench.scenarios",
                  "estimators on the MuJoCo scenes S1/S2 (push)"),
}
