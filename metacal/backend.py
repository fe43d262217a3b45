"""Execution backends for work sharded by seed: local processes (default) or a Ray cluster.

:func:`map_shards` runs ``fn(shard)`` for every shard and returns the results in shard
order. Each shard carries its own seeds, so the result depends only on the shards, never on
where or in which order they run: ``--backend ray`` gives results identical to
``--backend local`` (and to one process) for the same seeds.

- ``local``: ``workers`` processes (``concurrent.futures``, spawn context; ``workers = 1``
  runs in this process);
- ``ray``: ``ray.init(address=ADDR)`` (``None``: start a local Ray with ``workers`` CPUs;
  ``"auto"`` or ``"ray://host:10001"``: join a running cluster), one remote task per shard.
  Ray is imported only here (``pip install metacal[ray]``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from metacal import MetacalError

BACKENDS = ("local", "ray")


def map_shards(fn: Callable[[Any], Any], shards: Sequence, *, backend: str = "local",
               workers: int = 1, address: str | None = None) -> list:
    """``[fn(s) for s in shards]`` on the chosen backend (module docstring). ``fn`` must be a
    module-level function and the shards picklable."""
    if backend not in BACKENDS:
        raise MetacalError(f"unknown backend {backend!r}; choose from {', '.join(BACKENDS)}")
    if int(workers) != workers or workers < 1:
        raise MetacalError(f"workers must be a positive integer, got {workers}")
    shards = list(shards)
    if backend == "ray":
        return _ray_map(fn, shards, workers, address)
    if address is not None:
        raise MetacalError("--address needs --backend ray")
    if workers == 1 or len(shards) <= 1:
        return [fn(s) for s in shards]
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=min(workers, len(shards)),
                             mp_context=mp.get_context("spawn")) as pool:
        return list(pool.map(fn, shards))


def _ray_map(fn: Callable, shards: list, workers: int, address: str | None) -> list:
    try:
        import ray
    except ImportError:
        raise MetacalError("--backend ray needs Ray: pip install 'metacal[ray]'") from None
    started = False
    if not ray.is_initialized():
        try:
            if address is None:
                ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
            else:
                ray.init(address=address, log_to_driver=False)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise MetacalError(f"cannot start or reach Ray ({exc})".splitlines()[0]) from None
        started = True
    try:
        remote = ray.remote(num_cpus=1)(fn)
        return ray.get([remote.remote(s) for s in shards])
    finally:
        if started:
            ray.shutdown()
