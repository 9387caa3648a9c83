"""Work spread over processes, safely: spawned workers, results in order, progress per item.

Processes are spawned, never forked: a forked child of a process that holds threads (OpenCV's
and BLAS's pools, a progress bar's monitor) can deadlock on a lock the parent held. Scripts that
call this with ``jobs > 1`` need the usual ``if __name__ == "__main__":`` guard.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool


def default_jobs() -> int:
    """The machine's cores."""
    return os.cpu_count() or 1


def _ignore_interrupts():
    """Worker initializer: Ctrl-C (sent to the whole process group) is the parent's to handle;
    the parent cancels the pending work and the workers end after their current item."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def process_map(fn, items: list, jobs: int | None = None, progress=None, weight=None) -> list:
    """[fn(item) for item in items], over ``jobs`` spawned processes.

    fn must be a module-level function and the items picklable. ``progress(n)`` is called as
    results arrive, with ``weight(item)`` (default 1) per item. Falls back to this process when
    workers cannot start.
    """
    jobs = default_jobs() if jobs is None else jobs
    weight = weight or (lambda item: 1)
    if jobs > 1 and len(items) > 1:
        try:
            out = []
            pool = ProcessPoolExecutor(min(jobs, len(items)),
                                       mp_context=multiprocessing.get_context("spawn"),
                                       initializer=_ignore_interrupts)
            try:
                for item, res in zip(items, pool.map(fn, items)):
                    out.append(res)
                    if progress:
                        progress(weight(item))
            except BaseException:  # an error or an interrupt: drop the work not yet started
                pool.shutdown(wait=False, cancel_futures=True)
                raise
            pool.shutdown()
            return out
        except BrokenProcessPool:
            pass  # workers could not start: do it here
    out = []
    for item in items:
        out.append(fn(item))
        if progress:
            progress(weight(item))
    return out
