"""``metacal bench TARGET``: each target is a module of :mod:`metacal.bench` with
``add_arguments(parser)`` and ``run(args)``, imported only when it runs."""

from __future__ import annotations

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "sim": ("metacal.bench.sim", "simulator speed and the DFBC lemniscate figures"),
    "estimators": ("metacal.bench.estimators", "cost of one estimator step"),
    "mpc": ("metacal.bench.mpc", "MPC step time and tracking against ipopt"),
    "table1": ("metacal.bench.table1", "the paper's Table I (lemniscate, mismatch)"),
    "push": ("metacal.bench.push", "push-rod force estimation at hover"),
    "datagen": ("metacal.bench.datagen", "data-generation speed"),
    "train": ("metacal.bench.train", "training ablation (M, N) and Fig. 2"),
    "scenarios": ("metacal.bench.scenarios", "estimators on the MuJoCo scenes S1/S2 (push)"),
    "target": ("metacal.bench.target", "the C library on an emulated Cortex-M (QEMU)"),
}
