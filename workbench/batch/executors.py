"""The executors of a batch: the plan's tasks in this process, in a local pool of spawned
processes, or on Ray (``import ray`` only here: the ``scale`` extra).

Each executor is a generator of events: ("start", spec, None) when a task is handed to a
worker, ("retry", spec, None) when its worker died and it is queued again, ("done", spec,
result) when it ended, ("tick", None, None) now and then while waiting (to refresh the bar).
Closing the generator (Ctrl-C in the consumer) or an exception inside it stops every task.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import threading
import time
from collections import deque
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from tracker.errors import DataError
from workbench.batch.plan import Plan
from workbench.batch.tasks import TaskSpec, failed_result, run_task

Events = Iterator[tuple[str, Any, Any]]


def execute(plan: Plan, specs: list[TaskSpec], info: dict[str, Any]) -> Events:
    """The plan's executor over ``specs``: Ray, a pool of ``plan.workers`` processes, or this
    process. ``info`` receives Ray's start-up seconds and its workers."""
    if plan.executor == "ray":
        return run_ray(specs, plan.workers, plan.retries, plan.address, info)
    if (plan.workers or 1) > 1:
        return run_pool(specs, plan.workers, plan.retries)
    return run_serial(specs)


def run_serial(specs: list[TaskSpec]) -> Events:
    """In this process, one task after another (no retries: a crash here is the batch's)."""
    for spec in specs:
        yield "start", spec, None
        yield "done", spec, run_task(spec)


def run_pool(specs: list[TaskSpec], workers: int, retries: int) -> Events:
    """A ``ProcessPoolExecutor`` of ``workers`` spawned processes (spawn: no fork of a process
    holding threads). A worker that dies breaks the whole pool in concurrent.futures, which
    cannot tell which task killed it: every task in flight then is charged an attempt and
    resubmitted to a fresh pool (up to ``retries`` retries each; with ``--retries 0`` they all
    fail); tasks not started yet are unaffected. Ray retries only the task whose worker died."""
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    context = multiprocessing.get_context("spawn")
    pending = deque(specs)
    attempts: dict[str, int] = {}
    running: dict[Any, TaskSpec] = {}
    pool = None
    broken = False
    try:
        while pending or running:
            if pool is None:
                pool = ProcessPoolExecutor(workers, mp_context=context, initializer=worker_init,
                                           initargs=(os.getpid(),))
                broken = False
            while pending and len(running) < workers and not broken:
                spec = pending[0]
                try:
                    future = pool.submit(run_task, spec)
                except BrokenProcessPool:       # a worker died since the last wait
                    broken = True
                    break
                pending.popleft()
                attempts[spec.key] = attempts.get(spec.key, 0) + 1
                running[future] = spec
                yield "start", spec, None
            done, _ = wait(list(running), timeout=0.5, return_when=FIRST_COMPLETED)
            for future in done:
                spec = running.pop(future)
                try:
                    result = future.result()
                except BrokenProcessPool:
                    broken = True
                    if attempts[spec.key] <= retries:
                        pending.appendleft(spec)
                        yield "retry", spec, None
                        continue
                    result = failed_result(spec, "crash", f"its worker died ({attempts[spec.key]} "
                                           f"attempt(s); a local pool cannot tell which task "
                                           f"in flight killed it)", attempts[spec.key])
                result.attempts = attempts[spec.key]
                yield "done", spec, result
            if broken and not running:
                pool.shutdown(wait=True)
                pool = None
            if not done:
                yield "tick", None, None
    finally:
        if pool is not None:
            _terminate_pool(pool)


def _terminate_pool(pool) -> None:
    """Stop a pool now: SIGTERM its workers (running tasks die; their temporaries are removed
    by the batch), then let concurrent.futures clean up. ``_processes`` is private, but the
    public ``shutdown`` would wait for the running tasks to finish."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    for process in processes:
        with contextlib.suppress(Exception):
            process.terminate()
    for process in processes:
        with contextlib.suppress(Exception):
            process.join(timeout=5)
    # The workers are gone: the pool's manager thread sees it at once, so waiting is short,
    # and it closes the pool's queues (no "leaked semaphore" warning at exit).
    pool.shutdown(wait=True, cancel_futures=True)


def code_root() -> Path:
    """The folder holding the ``workbench`` and ``tracker`` packages this process imports."""
    import workbench

    return Path(workbench.__file__).resolve().parents[1]


def start_ray(address: str | None, workers: int | None) -> tuple[bool, float, int]:
    """Connect to Ray: (started here, start-up seconds, workers).

    Already initialised in this process (a test's or a notebook's instance): used as it is.
    No ``address``: a new local instance with ``workers`` CPUs (default 2; never another
    cluster of this machine, nor one ``RAY_ADDRESS`` names) whose workers import
    this process's code (PYTHONPATH = :func:`code_root`, so a checkout run in place behaves as
    the installed package); a small object store, the results are tiny. ``address``: join that
    cluster, whose workers must have this package installed (same version) and reach the data
    and output paths (docs/batch.md, "On a cluster"); ``workers`` defaults to its CPUs.
    """
    import logging

    import ray

    if ray.is_initialized():
        cpus = int(ray.cluster_resources().get("CPU", 1))
        return False, 0.0, workers or cpus
    start = time.perf_counter()
    options: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                               "logging_level": logging.WARNING}
    if address is None:
        workers = workers or 2
        path = os.pathsep.join(p for p in (str(code_root()), os.environ.get("PYTHONPATH"))
                               if p)
        # address="local": a new instance even where /tmp/ray/ray_current_cluster names
        # another (or a dead) one, which a bare ray.init() would try to join.
        options.update(address="local", num_cpus=workers, object_store_memory=128 * 1024 ** 2,
                       runtime_env={"env_vars": {"PYTHONPATH": path}})
    else:
        options["address"] = address
    try:
        ray.init(**options)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise DataError(f"--address {address}: cannot connect to Ray ({exc})") from None
    if workers is None:
        workers = max(1, int(ray.cluster_resources().get("CPU", 1)))
    return True, time.perf_counter() - start, workers


def run_ray(specs: list[TaskSpec], workers: int | None, retries: int, address: str | None,
            info: dict[str, Any]) -> Events:
    """Ray tasks, at most ``workers`` in flight. ``max_retries`` covers a worker's death;
    ``retry_exceptions`` stays off: a task reports its sequence's errors as a failed result
    (:func:`workbench.batch.tasks.run_task`), and an exception escaping it is a bug that would
    recur. Ctrl-C cancels the tasks in flight with ``force`` (a task ignores a polite cancel
    while in native code) and waits briefly for their workers to go, so no worker writes into
    OUT after the batch."""
    import ray
    from ray.exceptions import RayError

    started, seconds, workers = start_ray(address, workers)
    info.update(ray_startup_s=seconds, workers=workers)
    remote = ray.remote(num_cpus=1, max_retries=retries, retry_exceptions=False)(run_task)
    pending = deque(specs)
    running: dict[Any, TaskSpec] = {}
    try:
        while pending or running:
            while pending and len(running) < workers:
                spec = pending.popleft()
                running[remote.remote(spec)] = spec
                yield "start", spec, None
            ready, _ = ray.wait(list(running), num_returns=1, timeout=0.5)
            for ref in ready:
                spec = running.pop(ref)
                try:
                    result = ray.get(ref)
                except RayError as exc:
                    lines = [line for line in str(exc).splitlines() if line.strip()]
                    result = failed_result(spec, "crash", f"{type(exc).__name__}: "
                                           f"{lines[0] if lines else exc} (after {retries} "
                                           f"retries)", retries + 1)
                yield "done", spec, result
            if not ready:
                yield "tick", None, None
    finally:
        if running:
            for ref in running:
                with contextlib.suppress(Exception):
                    ray.cancel(ref, force=True)
            with contextlib.suppress(Exception):
                ray.wait(list(running), num_returns=len(running), timeout=5)
        if started:
            ray.shutdown()


def worker_init(parent_pid: int) -> None:
    """Start of a local pool worker: leave Ctrl-C to the batch (which terminates the pool at
    once) and die with the batch even when it is SIGKILLed (Linux's PR_SET_PDEATHSIG, and a
    thread watching the parent elsewhere), so no worker outlives it holding memory."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # tqdm's default lock is a multiprocessing lock, a named semaphore registered with the
    # batch's resource tracker: a worker terminated mid-task would leave it to be reported as
    # leaked at exit. The bars of a worker go to a captured buffer: a thread lock will do.
    from tqdm import tqdm

    tqdm.set_lock(threading.RLock())
    with contextlib.suppress(OSError, AttributeError):
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)     # PR_SET_PDEATHSIG
    if os.getppid() != parent_pid:      # the parent died before prctl took effect
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()
