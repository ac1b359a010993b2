"""Independent tasks over local processes or a Ray cluster, results as they finish: data shards, episodes."""

from __future__ import annotations

import os
from typing import Callable, Iterator

from redsdf.errors import InputError


def map_unordered(function: Callable, arguments: list[tuple], workers: int = 1,
                  ray_address: str | None = None) -> Iterator:
    """``function(*args)`` for every tuple in ``arguments``, yielded in the order they finish.

    ``function`` must be importable (a module-level function) and a pure function of its arguments, so that any
    process or Ray worker gives the same result. With ``ray_address`` the tasks run on that Ray cluster ("local"
    starts one here); otherwise on ``workers`` spawned processes (in this one for 1). On an error or an
    interrupt the tasks not started are dropped.
    """
    if ray_address:
        yield from _ray(function, arguments, ray_address)
    elif workers <= 1 or len(arguments) <= 1:
        for args in arguments:
            yield function(*args)
    else:
        yield from _processes(function, arguments, workers)


def _processes(function: Callable, arguments: list[tuple], workers: int) -> Iterator:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    # spawn, not fork: the parent holds Open3D and torch thread pools, which do not survive a fork
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_exit_with_parent, initargs=(os.getpid(),))
    try:
        futures = [pool.submit(function, *args) for args in arguments]
        for future in as_completed(futures):
            yield future.result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _exit_with_parent(parent: int) -> None:
    """In a worker: end when the process that started it is gone (killed, not just interrupted), so that no
    orphan goes on writing into a folder that a resumed run is writing into too."""
    import threading
    import time

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


def _ray(function: Callable, arguments: list[tuple], address: str) -> Iterator:
    """At most twice the cluster's CPUs in flight, so memory stays bounded."""
    try:
        import ray
    except ImportError:
        raise InputError("--ray needs Ray: pip install 'redsdf[ray]'") from None
    ray.init(address=None if address == "local" else address, ignore_reinit_error=True, include_dashboard=False,
             logging_level="ERROR")
    try:
        task = ray.remote(num_cpus=1)(function)
        limit = max(2, 2 * int(ray.cluster_resources().get("CPU", 1)))
        queue, running = list(arguments), []
        while queue or running:
            while queue and len(running) < limit:
                running.append(task.remote(*queue.pop(0)))
            done, running = ray.wait(running, num_returns=1)
            yield ray.get(done[0])
    finally:
        ray.shutdown()
