"""Independent jobs run side by side, behind one small interface: a local process pool (the
default, one job per core), a Ray cluster (``pip install goalgebra[ray]``), or this process.

    for index, result in run_jobs(trial_job, jobs, executor="process", workers=2): ...

Each job is seeded by its own arguments, so the same jobs give the same results on every
executor (each runs with one torch thread).
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any

EXECUTORS = ("process", "ray", "inline")


def _one_thread(fn: Callable, args: tuple) -> Any:
    """Run a job on one torch thread (results must not depend on where it runs)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return fn(*args)
    finally:
        torch.set_num_threads(threads)


def _exit_with_parent(parent: int) -> None:
    """Pool worker initializer: end the worker once the process that started it is gone. A
    killed parent would otherwise leave it training and saving into a folder whose lock died
    with the parent."""
    import threading
    import time

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


def run_jobs(fn: Callable, jobs: Sequence[tuple], executor: str = "process", workers: int = 2,
             address: str | None = None) -> Iterator[tuple[int, Any]]:
    """Yield ``(index, fn(*jobs[index]))`` as each job finishes. ``fn`` must be importable
    (a module-level function) for the process pool and Ray."""
    if executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {', '.join(EXECUTORS)}, not {executor!r}")
    if not jobs:
        return
    if executor == "inline":
        for i, args in enumerate(jobs):
            yield i, _one_thread(fn, args)
    elif executor == "process":
        yield from _process_pool(fn, jobs, workers)
    else:
        yield from _ray(fn, jobs, workers, address)


def _process_pool(fn: Callable, jobs: Sequence[tuple], workers: int) -> Iterator[tuple[int, Any]]:
    # spawn, not fork: a forked child inherits torch's thread pool state and can hang in it
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=context,
                             initializer=_exit_with_parent, initargs=(os.getpid(),)) as pool:
        pending = {pool.submit(_one_thread, fn, args): i for i, args in enumerate(jobs)}
        try:
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    yield pending.pop(future), future.result()
        except BaseException:
            for future in pending:
                future.cancel()
            raise


def _ray(fn: Callable, jobs: Sequence[tuple], workers: int,
         address: str | None) -> Iterator[tuple[int, Any]]:
    try:
        import ray
    except ImportError:
        raise ValueError("--executor ray needs Ray: pip install 'goalgebra[ray]'") from None
    started = not ray.is_initialized()
    if started:  # an existing cluster, or a local one of `workers` CPUs
        ray.init(address=address, num_cpus=None if address else workers,
                 include_dashboard=False, log_to_driver=False, logging_level="error")
    try:
        remote = ray.remote(num_cpus=1)(_one_thread)
        pending = {remote.remote(fn, args): i for i, args in enumerate(jobs)}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                yield pending.pop(ref), ray.get(ref)
    finally:
        if started:
            ray.shutdown()
