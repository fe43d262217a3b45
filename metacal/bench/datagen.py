"""``metacal bench datagen``: wall time of the ``meta-learn`` preset (500 rollouts of up to
10 s at 50 Hz; target <= 5 s). Two generations in one process: the first includes building the
CasADi Functions and loading (or, with ``--cold``, compiling into an empty cache) their native
code; the second is warm. ``results.json``: ``rollouts``, ``steps`` (valid samples),
``seconds`` (warm), ``seconds_first``, ``simulated_steps`` (B x T run), rates."""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from metacal.bench.provenance import save_results


def bench_datagen(*, preset: str = "meta-learn", rollouts: int | None = None, cold: bool = False,
                  out: Path) -> dict:
    """Run the benchmark of the module docstring; writes ``out/results.json`` and returns
    its content."""
    from metacal.api.datagen import estimated_bytes
    from metacal.io import check_allocation, check_output_dir
    from metacal.sim.datagen import generate, preset_config

    check_output_dir(out)
    cfg = preset_config(preset, rollouts=rollouts)
    check_allocation(estimated_bytes(cfg), f"datagen of {cfg.rollouts} rollouts")
    tmp = None
    if cold:
        tmp = tempfile.TemporaryDirectory(prefix="metacal-cache-")
        os.environ["METACAL_CACHE"] = tmp.name
    times = []
    for _ in range(2):
        t0 = time.perf_counter()
        data = generate(cfg)
        times.append(time.perf_counter() - t0)
    if tmp is not None:
        tmp.cleanup()
    steps = int(data["length"].sum())
    sim_steps = int(data["length"].shape[0] * data["t"].shape[0])
    res = {"preset": cfg.preset, "rollouts": cfg.rollouts, "steps": steps,
           "simulated_steps": sim_steps, "seconds": times[1], "seconds_first": times[0],
           "cold_compile": bool(cold), "target_seconds": 5.0,
           "rollout_steps_per_second": sim_steps / times[1], "config": cfg.to_dict()}
    save_results(out / "results.json", res)
    print(f"datagen {cfg.preset}: {cfg.rollouts} rollouts, {steps} valid steps "
          f"({sim_steps} simulated): {times[1]:.2f} s warm, {times[0]:.2f} s first "
          f"({'cold compile' if cold else 'cached native code'}) -> {out}")
    return res
