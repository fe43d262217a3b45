"""Execution backends for work sharded by seed: local processes (default) or a Ray cluster.

:func:`map_shards` runs ``fn(shard)`` for every shard and returns the results in shard
order. Each shard carries its own seeds, so the result depends only on the shards, never on
where or in which order they run: ``--backend ray`` gives results identical to
``--backend local`` (and to one process) for the same seeds.

- ``local``: ``workers`` processes (``concurrent.futures``, spawn context; ``workers = 1``
  runs in this process);
- ``ray``: ``ray.init(address=ADDR)`` (``None``: start a local Ray with ``workers`` CPUs;
  ``"auto"`` or ``"ray://host:10001"``: join a running cluster), one remote task per shard.
  Ray is imported only here (``pip install metacal[ray]``). A cluster address
  (``HOST:PORT`` or ``ray://HOST:PORT``) is first reached over TCP within
  :data:`RAY_CONNECT_TIMEOUT` seconds (``METACAL_RAY_TIMEOUT`` overrides), so an address
  where nothing listens is refused in one line instead of hanging; a Ray that fails to start
  or connect is refused with its reason.

``workers`` is at most :data:`MAX_WORKERS`.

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
MAX_WORKERS = 256
"""Largest ``workers`` accepted (processes of a local pool or CPUs of a local Ray)."""
RAY_CONNECT_TIMEOUT = 10.0
"""Seconds to reach a Ray cluster's address before the run is refused."""
_SESSION: dict = {}   # the open session: backend, workers, address, pool (local)


def check(backend: str, workers: int, address: str | None) -> None:
    """Refuse (one line) an unknown backend, a non-positive worker count, or an address
    without ``ray``."""
    if backend not in BACKENDS:
        raise MetacalError(f"unknown backend {backend!r}; choose from {', '.join(BACKENDS)}")
    if int(workers) != workers or not 1 <= workers <= MAX_WORKERS:
        raise MetacalError(f"workers must be an integer in [1, {MAX_WORKERS}], got {workers}")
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
    if address is not None:
        probe_address(address)
    try:
        if address is None:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    except Exception as exc:   # noqa: BLE001 -- ray.init raises bare Exception (start timeout)
        why = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:200]
        raise MetacalError(f"cannot start or reach Ray ({why})") from None
    return True


def connect_timeout() -> float:
    """:data:`RAY_CONNECT_TIMEOUT`, or ``METACAL_RAY_TIMEOUT`` (seconds) when set."""
    from metacal.env import env_number

    return env_number("METACAL_RAY_TIMEOUT", RAY_CONNECT_TIMEOUT,
                      "a positive number of seconds", low_open=True, high=1e6)


def probe_address(address: str) -> None:
    """Refuse (one line) a Ray address that is malformed or where nothing accepts a TCP
    connection within :func:`connect_timeout` seconds. ``auto`` (found by Ray itself from
    ``RAY_ADDRESS`` or the local session) is not probed."""
    import socket

    if address == "auto":
        return
    target = address.removeprefix("ray://")
    host, sep, port = target.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise MetacalError(f"--address {address!r}: expected auto, HOST:PORT or "
                           f"ray://HOST:PORT")
    timeout = connect_timeout()
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except TimeoutError:
        raise MetacalError(f"cannot reach Ray at {address}: no answer within {timeout:g} s "
                           f"(METACAL_RAY_TIMEOUT)") from None
    except OSError as exc:
        raise MetacalError(f"cannot reach Ray at {address}: "
                           f"{exc.strerror or type(exc).__name__}") from None


def _ray_map(fn: Callable, shards: list, workers: int, address: str | None) -> list:
    started = _ray_start(workers, address)
    import ray

    try:
        remote = ray.remote(num_cpus=1)(fn)
        return ray.get([remote.remote(s) for s in shards])
    finally:
        if started:
            ray.shutdown()
