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

A command that maps many times (a benchmark: one map per tuning batch and per evaluation
run) opens one :func:`session` around its work, so the process pool or the Ray connection
(and the workers' caches, e.g. compiled Functions) lives for the whole command instead of
one map. The commands' flags ``--backend``, ``--workers`` and ``--address`` are declared by
:func:`metacal.cli.common.add_backend_flags`; this module takes their plain values.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from metacal import MetacalError

BACKENDS = ("local", "ray")
_SESSION: dict = {}   # the open session: backend, workers, address, pool (local)


def check(backend: str, workers: int, address: str | None) -> None:
    """Refuse (one line) an unknown backend, a non-positive worker count, or an address
    without ``ray``."""
    if backend not in BACKENDS:
        raise MetacalError(f"unknown backend {backend!r}; choose from {', '.join(BACKENDS)}")
    if int(workers) != workers or workers < 1:
        raise MetacalError(f"workers must be a positive integer, got {workers}")
    if address is not None and backend != "ray":
        raise MetacalError("--address needs --backend ray")


def distributed(backend: str, workers: int) -> bool:
    """Whether work would leave this process (``ray``, or local with several workers)."""
    return backend == "ray" or workers > 1


@contextlib.contextmanager
def session(backend: str = "local", workers: int = 1, address: str | None = None
            ) -> Iterator[None]:
    """Keep the backend open for every :func:`map_shards` inside the ``with`` block (module
    docstring): one local process pool, or one Ray connection (started here, shut down at
    the end; a Ray already initialized by the caller is left running)."""
    check(backend, workers, address)
    if _SESSION:
        raise MetacalError("a backend session is already open")
    started = False
    _SESSION.update(backend=backend, workers=workers, address=address, pool=None)
    try:
        if backend == "ray":
            started = _ray_start(workers, address)
        elif workers > 1:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            _SESSION["pool"] = ProcessPoolExecutor(max_workers=workers,
                                                   mp_context=mp.get_context("spawn"))
        yield
    finally:
        pool = _SESSION.get("pool")
        _SESSION.clear()
        if pool is not None:
            pool.shutdown(cancel_futures=True)
        if started:
            import ray

            ray.shutdown()


def map_shards(fn: Callable[[Any], Any], shards: Sequence, *, backend: str = "local",
               workers: int = 1, address: str | None = None) -> list:
    """``[fn(s) for s in shards]`` on the chosen backend (module docstring), or on the open
    :func:`session` when the arguments name the same backend. ``fn`` must be a module-level
    function and the shards picklable."""
    check(backend, workers, address)
    shards = list(shards)
    open_ = _SESSION if (_SESSION and _SESSION["backend"] == backend
                         and _SESSION["workers"] == workers
                         and _SESSION["address"] == address) else None
    if backend == "ray":
        return _ray_map(fn, shards, workers, address)
    if workers == 1 or len(shards) <= 1:
        return [fn(s) for s in shards]
    if open_ is not None and open_["pool"] is not None:
        return list(open_["pool"].map(fn, shards))
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=min(workers, len(shards)),
                             mp_context=mp.get_context("spawn")) as pool:
        return list(pool.map(fn, shards))


def _ray_start(workers: int, address: str | None) -> bool:
    """Initialize Ray unless it is; returns whether this call started it."""
    try:
        import ray
    except ImportError:
        raise MetacalError("--backend ray needs Ray: pip install 'metacal[ray]'") from None
    if ray.is_initialized():
        return False
    try:
        if address is None:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise MetacalError(f"cannot start or reach Ray ({exc})".splitlines()[0]) from None
    return True


def _ray_map(fn: Callable, shards: list, workers: int, address: str | None) -> list:
    started = _ray_start(workers, address)
    import ray

    try:
        remote = ray.remote(num_cpus=1)(fn)
        return ray.get([remote.remote(s) for s in shards])
    finally:
        if started:
            ray.shutdown()
