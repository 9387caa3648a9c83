"""Work spread over processes, safely: spawned workers, results in order, progress per item.

Processes are spawned, never forked: a forked child of a process that holds threads (OpenCV's
and BLAS's pools, a progress bar's monitor) can deadlock on a lock the parent held. Scripts that
call this with ``jobs > 1`` need the usual ``if __name__ == "__main__":`` guard.

Two failures are told apart. Workers that cannot start (no process can be spawned, or a worker
dies before it takes any item) leave the work to this process. A worker that dies while on an
item (a crash in native code, the out-of-memory killer, ``os._exit``) takes the pool down with
it: the items it and its siblings were on are run again, one at a time, each in a process of its
own; an item that kills that process too is a ``WorkerDied`` error naming it, and the items no
worker had started go on in a new pool. Progress counts each item once, when its result arrives.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import threading
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool

from ceilnav.errors import CeilnavError

_STARTED = None  # in a worker: the pipe on which it says which item it starts


class WorkerDied(CeilnavError):
    """A worker process died (ended without an exception) while on one item, every time."""

    def __init__(self, what: str):
        self.what = what
        super().__init__(f"a worker process died while on {what} (a crash without a Python "
                         "error: native code or out of memory); run with --jobs 1 to see it "
                         "in one process")

    def __reduce__(self):
        return type(self), (self.what,)


def default_jobs() -> int:
    """The machine's cores."""
    return os.cpu_count() or 1


def _init_worker(started):
    """Worker initializer: Ctrl-C (sent to the whole process group) is the parent's to handle;
    the parent cancels the pending work and the workers end after their current item. Keeps
    the pipe on which ``_traced`` says which item this worker starts."""
    global _STARTED
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _STARTED = started


def _traced(fn, index, item):
    # one write of a few bytes, atomic on a pipe (no lock): the parent reads it even when this
    # process dies in fn
    _STARTED.send(index)
    return fn(item)


def _ready():
    return os.getpid()


@contextlib.contextmanager
def _sigint_ignored():
    """SIGINT ignored while workers are spawned: they inherit it from their first instruction
    (Python keeps an inherited SIG_IGN), so a Ctrl-C to the process group while one is still
    importing prints no traceback from it. Only the main thread can set signals."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


class _PoolCannotStart(Exception):
    pass


def process_map(fn, items: list, jobs: int | None = None, progress=None, weight=None,
                describe=None) -> list:
    """[fn(item) for item in items], over ``jobs`` spawned processes (default: one per core).

    fn must be a module-level function and the items picklable. ``progress(n)`` is called as
    results arrive, with ``weight(item)`` (default 1) per item, once per item.
    ``describe(item)`` names an item in a ``WorkerDied`` error (default ``item 3 of 10``).
    An exception raised by fn comes out of this call as it was raised.

    Example:
        >>> process_map(abs, [-1, 2, -3], jobs=1)
        [1, 2, 3]
    """
    jobs = default_jobs() if jobs is None else jobs
    weight = weight or (lambda item: 1)
    results: dict = {}

    def done(i, res):
        results[i] = res
        if progress:
            progress(weight(items[i]))

    todo = list(range(len(items)))
    if jobs > 1 and len(items) > 1:
        while todo:
            try:
                suspects = _run_pool(fn, items, todo, min(jobs, len(todo)), done)
            except _PoolCannotStart:
                break  # the rest in this process
            for i in suspects:  # alone, each in a process of its own
                try:
                    _run_pool(fn, items, [i], 1, done, alone=True)
                except (_PoolCannotStart, BrokenProcessPool):
                    n = len(items)
                    raise WorkerDied(describe(items[i]) if describe else
                                     f"item {i + 1} of {n}") from None
            todo = [i for i in todo if i not in results]
    for i in todo:
        if i not in results:
            done(i, fn(items[i]))
    return [results[i] for i in range(len(items))]


def _run_pool(fn, items, todo, workers, done, alone=False) -> list:
    """Run items[todo] in a new pool of ``workers``, calling done(i, result) per result.
    Returns [] when all are done, else (the pool broke: a worker died) the indices of the items
    that had started and not finished. Raises _PoolCannotStart when no worker starts or the
    pool broke before any item started; BrokenProcessPool when it broke and ``alone``."""
    ctx = multiprocessing.get_context("spawn")
    started, tell = ctx.Pipe(duplex=False)
    seen = set()
    try:
        pool = ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker,
                                   initargs=(tell,))
    except OSError:
        raise _PoolCannotStart from None
    try:
        if not alone:
            with _sigint_ignored():
                probe = pool.submit(_ready)
            probe.result()
    except (BrokenProcessPool, OSError):
        pool.shutdown(wait=True, cancel_futures=True)
        raise _PoolCannotStart from None
    except BaseException:  # an interrupt while the first worker starts
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    ok, broken = set(), False
    try:
        with _sigint_ignored():  # the workers are spawned in submit
            futures = {pool.submit(_traced, fn, i, items[i]): i for i in todo}
        for fut in as_completed(futures):
            try:
                res = fut.result()
            except BrokenProcessPool:
                broken = True
                break
            done(futures[fut], res)
            ok.add(futures[fut])
            _drain(started, seen)  # the pipe never fills
        if broken:  # results that arrived before the pool broke count
            for fut, i in futures.items():
                if i not in ok and fut.done() and not fut.cancelled() and (
                        fut.exception() is None):
                    done(i, fut.result())
                    ok.add(i)
    except BaseException:  # an error or an interrupt: drop the work not yet started
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True, cancel_futures=True)
    if not broken:
        return []
    if alone:
        raise BrokenProcessPool("the worker died")
    _drain(started, seen)
    suspects = sorted((seen & set(todo)) - ok)
    if not suspects:
        raise _PoolCannotStart
    return suspects


def _drain(started, seen: set) -> None:
    while started.poll():
        seen.add(started.recv())
