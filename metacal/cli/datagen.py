"""``metacal datagen``: domain-randomized rollouts -> dataset ``.npz`` (:mod:`metacal.sim.datagen`).

The output is written atomically: a failed or interrupted run leaves any existing file intact,
and the hidden temporary of a killed run is removed by the next write to the same place
(:mod:`metacal.io`). A run that would need more memory than available is refused up front.
"""

from __future__ import annotations

from pathlib import Path

from metacal.api.datagen import estimated_bytes
from metacal.cli.common import (
    add_backend_flags,
    beside_file,
    nonneg_int,
    positive_int,
    saves_config,
    show_progress,
)
from metacal.sim.sensors import TRACKS


def add_arguments(p) -> None:
    from metacal.sim.datagen import PRESETS

    p.add_argument("--preset", required=True, choices=tuple(PRESETS))
    p.add_argument("--rollouts", type=positive_int, default=None,
                   help="number of rollouts (default: the preset's, 500 / 200)")
    p.add_argument("--seed", type=nonneg_int, default=0)
    p.add_argument("--track", default=None, choices=TRACKS, help="measurement track (default imu)")
    p.add_argument("--shards", type=positive_int, default=1,
                   help="split the rollouts into this many seeded shards (default 1)")
    add_backend_flags(p, "the shards (results depend only on --shards)")
    from metacal.cli.simulate import add_imu_flags

    add_imu_flags(p)
    p.add_argument("--plant", default=None, choices=("casadi", "mujoco"),
                   help="true plant (default: the preset's; payload and wind are MuJoCo)")
    p.add_argument("--out", type=Path, required=True, help="dataset .npz to write")


@saves_config(beside_file)
def run(args) -> int:
    from metacal import MetacalError
    from metacal.io import check_allocation, check_output_dir
    from metacal.sim.datagen import preset_config, run_datagen

    if args.out.suffix != ".npz":
        raise MetacalError(f"--out must be a .npz file, got {args.out}")
    if args.out.is_dir():
        raise MetacalError(f"cannot write {args.out}: it is an existing directory")
    check_output_dir(args.out.parent)
    from metacal.cli.simulate import imu_options

    cfg = preset_config(args.preset, rollouts=args.rollouts, seed=args.seed, track=args.track,
                        plant=args.plant, **imu_options(args))
    check_allocation(estimated_bytes(cfg), f"datagen of {cfg.rollouts} rollouts")
    from tqdm import tqdm

    if args.shards > 1 or args.backend != "local" or args.workers > 1 or args.address:
        from metacal.backend import map_shards
        from metacal.sim.datagen import run_sharded

        stats = run_sharded(cfg, args.out, args.shards, lambda fn, shards: map_shards(
            fn, shards, backend=args.backend, workers=args.workers, address=args.address))
    else:
        stats = run_datagen(cfg, args.out, progress=lambda it: tqdm(
            it, desc=f"datagen {cfg.preset}", unit="step", leave=False,
            disable=not show_progress(args)))
    print(f"datagen {cfg.preset}: {stats['rollouts']} rollouts, {stats['steps']} valid steps "
          f"in {stats['seconds']:.2f} s (+{stats['write_seconds']:.2f} s write) -> {args.out}")
    return 0
