"""Independent jobs run side by side, behind one small interface: a local process pool (the
default, one job per core), a Ray cluster (``pip install goalgebra[ray]``), or this process.

    for index, result in run_jobs(trial_job, jobs, executor="process", workers=2): ...

Each job is seeded by its own arguments, so the same jobs give the same results on every
executor (each runs with one torch thread). Jobs start in their order, one as each worker
frees, so that ``admit`` can decide at that moment whether a job still starts (a time limit);
a job whose inputs another job makes (``ready`` False) waits, and later ones go before it.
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
             address: str | None = None, admit: Callable[[int], bool] | None = None,
             ready: Callable[[int], bool] | None = None) -> Iterator[tuple[int, Any]]:
    """Yield ``(index, fn(*jobs[index]))`` as each job finishes. ``fn`` must be importable
    (a module-level function) for the process pool and Ray. ``admit(index)``, asked when a
    job's turn comes, False: that job is left out (never started, never yielded).
    ``ready(index)`` False: the job's inputs are not made yet; it keeps its turn and the first
    ready job after it starts instead (asked again as each job finishes, so a job that makes
    another's inputs must be yielded before that one is ready). Jobs never ready are not
    started."""
    if executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {', '.join(EXECUTORS)}, not {executor!r}")
    if not jobs:
        return
    waiting = list(range(len(jobs)))

    def next_job() -> int | None:
        while True:
            i = next((i for i in waiting if ready is None or ready(i)), None)
            if i is None:
                return None
            waiting.remove(i)
            if admit is None or admit(i):
                return i
    if executor == "inline":
        while (i := next_job()) is not None:
            yield i, _one_thread(fn, jobs[i])
    elif executor == "process":
        yield from _process_pool(fn, jobs, workers, next_job)
    else:
        yield from _ray(fn, jobs, workers, address, next_job)


def _process_pool(fn: Callable, jobs: Sequence[tuple], workers: int,
                  next_job: Callable[[], int | None]) -> Iterator[tuple[int, Any]]:
    # spawn, not fork: a forked child inherits torch's thread pool state and can hang in it
    context = multiprocessing.get_context("spawn")
    workers = min(workers, len(jobs))
    with ProcessPoolExecutor(max_workers=workers, mp_context=context,
                             initializer=_exit_with_parent, initargs=(os.getpid(),)) as pool:
        pending: dict = {}

        def fill() -> None:
            while len(pending) < workers and (i := next_job()) is not None:
                pending[pool.submit(_one_thread, fn, jobs[i])] = i
        fill()
        try:
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                finished = [(pending.pop(future), future) for future in done]
                fill()  # before yielding: no worker waits on the caller
                for i, future in finished:
                    yield i, future.result()
                fill()  # what the caller filed may have made a waiting job ready
        except BaseException:
            for future in pending:
                future.cancel()
            raise


def check_reachable(address: str, timeout: float = 5.0) -> None:
    """ValueError in one line when nothing listens at a ``host:port`` cluster address (Ray's
    own error for it is about authentication tokens); other forms (``auto``, ``ray://``) are
    left to Ray."""
    import socket

    host, _, port = address.rpartition(":")
    if not host or not port.isdigit() or "/" in address:
        return
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as error:
        raise ValueError(f"--address {address}: no Ray cluster answers there "
                         f"({error.strerror or error})") from None


def _ray(fn: Callable, jobs: Sequence[tuple], workers: int, address: str | None,
         next_job: Callable[[], int | None]) -> Iterator[tuple[int, Any]]:
    try:
        import ray
    except ImportError:
        raise ValueError("--executor ray needs Ray: pip install 'goalgebra[ray]'") from None
    started = not ray.is_initialized()
    if started:  # an existing cluster, or a local one of `workers` CPUs
        if address:
            check_reachable(address)
        try:
            ray.init(address=address, num_cpus=None if address else workers,
                     include_dashboard=False, log_to_driver=False, logging_level="error")
        except ConnectionError as error:
            raise ValueError(f"cannot join the Ray cluster at {address}: "
                             f"{str(error).splitlines()[0] if str(error) else error}") from None
    try:
        remote = ray.remote(num_cpus=1)(_one_thread)
        slots = max(1, int(ray.cluster_resources().get("CPU", workers)))
        pending: dict = {}
        while True:
            while len(pending) < slots and (i := next_job()) is not None:
                pending[remote.remote(fn, jobs[i])] = i
            if not pending:
                break
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                yield pending.pop(ref), ray.get(ref)
    finally:
        if started:
            ray.shutdown()
