"""``metacal bench scenarios``: the flags of :func:`metacal.bench.scenarios.run_scenarios`."""

from __future__ import annotations

from metacal.api.vehicles import CONTROLLERS, vehicle
from metacal.backend import session
from metacal.bench.common import Models, parse_methods
from metacal.bench.distributed import sharding
from metacal.bench.scenarios import run_scenarios, scenario_names
from metacal.cli.bench.common import add_monte_carlo_flags
from metacal.cli.common import final_out, positive_int, saves_config
from metacal.sim.sensors import TRACKS


def add_arguments(p) -> None:
    p.add_argument("--scenarios", default="payload,wind",
                   help="comma-separated subset of payload, wind, push")
    p.add_argument("--controller", default="dfbc", choices=CONTROLLERS)
    p.add_argument("--track", default="imu", choices=TRACKS, help="measurement track")
    add_monte_carlo_flags(p, "results/bench/scenarios", None,
                          "s (default: the scenario's, 10 s; push 20 s)")
    p.add_argument("--threads", type=positive_int, default=2, help="MuJoCo rollout threads")
    p.add_argument("--no-render", action="store_true", help="skip the MuJoCo image strip")


@saves_config()
def run(args) -> int:
    names = scenario_names(args.scenarios)
    params = vehicle(args.vehicle)
    models = Models.load(params, args.model, args.drag_model)   # missing: reported per method
    methods = parse_methods(args.methods)
    with session(args.backend, args.workers, args.address):
        run_scenarios(params, names, models=models, methods=methods, out=args.out,
                      track=args.track, controller=args.controller, seeds=args.seeds,
                      tuning_seeds=args.tuning_seeds, duration=args.duration, grid=args.grid,
                      threads=args.threads, render=not args.no_render,
                      shard=sharding(models, args.backend, args.workers, args.address),
                      backend={"backend": args.backend, "workers": args.workers})
    print(f"-> {final_out(args)}")
    return 0
