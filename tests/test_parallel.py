"""ceilnav.infra.parallel: a worker that dies on an item is told apart from workers that cannot
start; results in order, progress counted once per item."""

import os
from pathlib import Path

import pytest

from ceilnav.infra import parallel
from ceilnav.infra.parallel import WorkerDied, process_map


def _square_or_die(item):
    """item (i, marker): the square of i; i == 5 ends its process with os._exit(1), always
    (marker None) or the first time only (marker: a file it creates)."""
    i, marker = item
    if i == 5:
        if marker is None:
            os._exit(1)
        if not Path(marker).exists():
            Path(marker).write_text("died once\n")
            os._exit(1)
    return i * i


def test_a_worker_that_dies_on_an_item_is_an_error_naming_it():
    counted = []
    with pytest.raises(WorkerDied, match="item number 5") as e:
        process_map(_square_or_die, [(i, None) for i in range(12)], jobs=2,
                    progress=counted.append, describe=lambda it: f"item number {it[0]}")
    assert "--jobs 1" in str(e.value) and "\n" not in str(e.value)
    assert sum(counted) <= 11  # never more than the items that gave a result


def test_a_worker_that_died_once_reruns_only_the_unfinished_items_counted_once(tmp_path):
    counted = []
    items = [(i, str(tmp_path / "marker")) for i in range(12)]
    out = process_map(_square_or_die, items, jobs=2, progress=counted.append)
    assert (tmp_path / "marker").exists()  # item 5 did kill its first worker
    assert out == [i * i for i in range(12)]
    assert sum(counted) == 12 and len(counted) == 12


class _NoPool:
    def __init__(self, *args, **kwargs):
        raise OSError("no semaphores here")


def test_workers_that_cannot_start_leave_the_work_to_this_process(monkeypatch):
    monkeypatch.setattr(parallel, "ProcessPoolExecutor", _NoPool)
    counted = []
    out = process_map(abs, list(range(-4, 4)), jobs=2, progress=counted.append,
                      weight=lambda x: 2)
    assert out == [4, 3, 2, 1, 0, 1, 2, 3] and sum(counted) == 16


def _fail_on_three(x):
    if x == 3:
        raise ValueError("three")
    return x


def test_an_exception_in_a_worker_comes_out_as_raised():
    with pytest.raises(ValueError, match="three"):
        process_map(_fail_on_three, list(range(8)), jobs=2)
