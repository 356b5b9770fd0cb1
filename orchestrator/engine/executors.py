"""Where a sweep's points are evaluated: in this process, in local worker processes (``--jobs``), or
on a Dask distributed cluster (``--scheduler``). Every executor returns the same rows, bit for bit,
in grid order; a point that fails is reported with its error and costs no other point.

Policy, and why:

* Every point is evaluated with one BLAS thread (threadpoolctl), in every executor: OpenBLAS'
  results depend on its thread count (a 1536-state spectral radius differs in the 14th digit
  between 1 and 2 threads), and the parallelism is across points anyway.
* Local workers are ``fork``\\ed when this process is single-threaded and has not loaded Zenoh
  (the command line: the pool starts before the progress bar's thread), so they start in
  milliseconds with everything imported; otherwise (a notebook's threads, a Zenoh runtime that
  a fork would inherit half-alive) they come from a ``forkserver`` that preloads this module.
  Eigen and simulate points travel in guided chunks (few round trips, a short tail), lockstep
  points one at a time.
* A local worker that dies (the OOM killer, a crash) breaks the pool: the points not yet done
  are evaluated again in a fresh pool one per task, and if a worker dies again, one at a time,
  so that a death that repeats is reported on its own point ("its worker process died").
* Dask: one task per point (``distributed.Client.submit``); the cluster retries the tasks of a
  worker that died (its ``allowed-failures``) and then reports ``KilledWorker`` for that point.
  A lockstep point runs its peers on the worker's host; run workers with ``--nthreads 1``.
* Ctrl-C: nothing new starts; local workers are stopped (a lockstep worker stops its peers
  first, within TERMINATE_GRACE_S), outstanding Dask tasks are cancelled (a running task ends
  on its worker), and :class:`SweepInterrupted` carries the points done.
"""

from __future__ import annotations

import multiprocessing
import os
import secrets
import signal
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any, Callable, Sequence

from haptic_coop.orchestrator.config import ConfigError
from haptic_coop.orchestrator.engine.sweep import Point, evaluate_point
from haptic_coop.orchestrator.exit_status import ExitStatus

CONNECT_TIMEOUT_S = 5.0  # a --scheduler not answering by then, or without a worker by then: exit 2
TERMINATE_GRACE_S = 10.0  # stopped local workers not gone by then are killed
CHUNK_SHARE = 2  # eigen/simulate: a chunk is 1/(CHUNK_SHARE·jobs) of the points left …
MAX_CHUNK = 16  # … at most this many (lockstep points go one by one)

__all__ = ["Outcome", "SweepInterrupted", "check_jobs", "default_jobs", "run_points"]


@dataclass(frozen=True)
class Outcome:
    """A point's row (its computed columns), or why it has none."""

    index: int
    row: dict[str, Any] | None
    error: str | None = None


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C during a sweep; ``outcomes``: the points done by then, {index: Outcome}."""

    def __init__(self, outcomes: dict[int, Outcome]):
        super().__init__("sweep interrupted")
        self.outcomes = outcomes


def cores() -> int:
    """The cores this process may run on (its affinity, which a container's cpuset limits)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def default_jobs(method: str, max_users: int) -> int:
    """``--jobs`` when not given: every core for eigen and simulate points; for lockstep points as
    many runs as the cores allow with ``max_users`` peer processes each."""
    if method == "lockstep":
        return max(1, cores() // max(1, max_users))
    return cores()


def check_jobs(jobs: Any, name: str = "--jobs") -> int:
    """``jobs`` if it is a whole number >= 1, else ConfigError naming it as ``name``."""
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ConfigError(f"{name}: must be a whole number >= 1, got {jobs!r}")
    return jobs


def _outcome(point: Point) -> Outcome:
    try:
        return Outcome(point.index, evaluate_point(point))
    except Exception as exc:  # the point's own failure: reported on its row, the sweep goes on
        return Outcome(point.index, None, f"{type(exc).__name__}: {exc}")


def _one_blas_thread() -> Any:
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1)


# ---------------------------------------------------------------- local worker processes

_BUSY = False  # a worker is inside a point
_LOCKSTEP = False  # its points are lockstep runs (a run stops its peers, it must not vanish)


def _worker_signal(signum, frame) -> None:
    """SIGTERM / SIGHUP from the parent (:func:`_stop`): a lockstep run in progress is interrupted
    (KeyboardInterrupt: it stops its peers and returns); otherwise the worker ends at once, quietly."""
    if _BUSY and _LOCKSTEP:
        from haptic_coop.orchestrator.engine.launch import interrupt_handler

        interrupt_handler(signum, frame)
    else:
        os._exit(128 + signum)


def _init_worker(lockstep: bool) -> None:
    global _LOCKSTEP
    _LOCKSTEP = lockstep
    _one_blas_thread()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a terminal's Ctrl-C reaches us too: the parent decides
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, _worker_signal)


def _evaluate_chunk(points: list[Point]) -> list[Outcome]:
    global _BUSY
    out = []
    for p in points:
        _BUSY = True
        try:
            out.append(_outcome(p))
        finally:
            _BUSY = False
    return out


def _context() -> Any:
    if threading.active_count() == 1 and "zenoh" not in sys.modules:
        return multiprocessing.get_context("fork")
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload([__name__])
    return ctx


def _stop(workers: set) -> None:
    """SIGTERM every worker, wait for them (a lockstep one stops its peers), SIGKILL the rest; a
    second Ctrl-C meanwhile does not cut this short (orchestrator.engine.launch.ignore_interrupts)."""
    from haptic_coop.orchestrator.engine.launch import ignore_interrupts

    with ignore_interrupts():
        for w in workers:
            w.terminate()
        deadline = time.monotonic() + TERMINATE_GRACE_S
        for w in workers:
            w.join(max(0.0, deadline - time.monotonic()))
            if w.is_alive():
                w.kill()
                w.join(1.0)


def _chunks(points: list[Point], jobs: int, chunked: bool) -> list[list[Point]]:
    """Guided chunks: a share of what is left each (at most MAX_CHUNK), down to single points at the
    end, so that the round trips are few and the last worker does not finish long after the others."""
    if not chunked:
        return [[p] for p in points]
    out, i = [], 0
    while i < len(points):
        size = max(1, min(MAX_CHUNK, (len(points) - i) // (CHUNK_SHARE * jobs)))
        out.append(points[i : i + size])
        i += size
    return out


def _pool_round(
    points: list[Point], jobs: int, chunked: bool, lockstep: bool, done: dict[int, Outcome], on_done
) -> list[Point]:
    """Evaluate ``points`` in a fresh pool into ``done``; the points left undone if a worker died."""
    chunks = _chunks(points, jobs, chunked)
    before = set(multiprocessing.active_children())
    pool = ProcessPoolExecutor(
        max_workers=min(jobs, len(chunks)), mp_context=_context(), initializer=_init_worker, initargs=(lockstep,)
    )
    workers: set = set()
    try:
        futures = [pool.submit(_evaluate_chunk, c) for c in chunks]
        workers = set(multiprocessing.active_children()) - before
        for fut in as_completed(futures):
            try:
                outcomes = fut.result()
            except BrokenProcessPool:
                return [p for p in points if p.index not in done]
            for o in outcomes:
                done[o.index] = o
                on_done(o)
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        _stop(workers | (set(multiprocessing.active_children()) - before))
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    return []


def _local(points: list[Point], jobs: int, lockstep: bool, done: dict[int, Outcome], on_done) -> None:
    todo = _pool_round(points, jobs, not lockstep, lockstep, done, on_done)
    if todo:
        todo = _pool_round(todo, jobs, False, lockstep, done, on_done)
    for p in todo:  # a worker died twice: one point at a time, so a death names its point
        if p.index not in done and _pool_round([p], 1, False, lockstep, done, on_done):
            done[p.index] = Outcome(p.index, None, "its worker process died (killed, or crashed) twice")
            on_done(done[p.index])


# ---------------------------------------------------------------- a Dask cluster


def _dask_task(point: Point) -> Outcome:
    _one_blas_thread()  # for the worker process, as a local worker's (module docstring)
    return _outcome(point)


def _connect(address: str) -> Any:
    try:
        from distributed import Client
    except ImportError:
        raise ConfigError(
            f"--scheduler {address}: needs dask's distributed package: pip install 'haptic-coop[cluster]'"
        ) from None
    try:
        client = Client(address, timeout=f"{CONNECT_TIMEOUT_S}s", set_as_default=False)
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(f"--scheduler {address}: no Dask scheduler answers there ({why})") from None
    try:  # a cluster without workers would take the tasks and never run them
        client.wait_for_workers(1, timeout=CONNECT_TIMEOUT_S)
    except TimeoutError:
        client.close()
        raise ConfigError(
            f"--scheduler {address}: the cluster has no workers (none joined within {CONNECT_TIMEOUT_S:g} s)"
        ) from None
    return client


def _dask(points: list[Point], address: str, done: dict[int, Outcome], on_done) -> None:
    from distributed import as_completed as dask_completed

    token = secrets.token_hex(4)
    with _connect(address) as client:
        futures = {
            client.submit(_dask_task, p, key=f"haptic-coop-point-{token}-{p.index}", pure=False): p for p in points
        }
        try:
            for fut in dask_completed(list(futures), loop=client.loop):
                p = futures[fut]
                if fut.status == "finished":
                    o = fut.result()
                else:
                    exc = fut.exception() if fut.status == "error" else None
                    o = Outcome(p.index, None, f"{type(exc).__name__}: {exc}" if exc else f"task {fut.status}")
                done[p.index] = o
                on_done(o)
        except BaseException:
            client.cancel(list(futures))
            raise


# ---------------------------------------------------------------- the one entry


def run_points(
    points: Sequence[Point],
    *,
    jobs: int = 1,
    scheduler: str | None = None,
    on_done: Callable[[Outcome], None] | None = None,
) -> list[Outcome]:
    """Evaluate every point; their outcomes in the order of ``points``.

    ``jobs``: local worker processes (1: in this process); ``scheduler``: a Dask scheduler's address
    (``tcp://HOST:PORT``), which replaces them. ``on_done(outcome)``: after each point, in this
    process's main thread (progress). Raises :class:`SweepInterrupted` on Ctrl-C, ConfigError for a
    scheduler that does not answer.
    """
    points = list(points)
    report = on_done or (lambda o: None)
    done: dict[int, Outcome] = {}  # every executor fills it as points end: what an interruption keeps
    lockstep = any(p.method == "lockstep" for p in points)
    try:
        if scheduler is not None:
            _dask(points, scheduler, done, report)
        elif check_jobs(jobs) > 1 and len(points) > 1:
            _local(points, jobs, lockstep, done, report)
        else:
            with _one_blas_thread():
                for p in points:
                    o = done[p.index] = _outcome(p)
                    report(o)
                    if (o.row or {}).get("exit_status") == ExitStatus.INTERRUPTED:
                        raise KeyboardInterrupt  # a lockstep run in this process caught the Ctrl-C
    except KeyboardInterrupt:
        raise SweepInterrupted(dict(done)) from None
    return [done[p.index] for p in points]
