"""spikefuse.parallel.run_tasks: the same results, in task order, here, in a pool and on Ray;
failed tasks retried, then reported."""

from __future__ import annotations

import functools
import os

import pytest

from spikefuse.parallel import TaskFailure, failures_report, run_tasks


class _Square:
    """A runner with per-worker state: it counts the tasks its worker ran."""

    def __init__(self, offset: int):
        self.offset = offset
        self.ran = 0

    def __call__(self, task):
        self.ran += 1
        if task == "boom":
            raise ValueError("bad\ntask")
        if isinstance(task, tuple):  # ("flaky", marker file): fails once, then works
            path = task[1]
            if not os.path.exists(path):
                open(path, "w").close()
                raise RuntimeError("first attempt fails")
            return "recovered"
        return task * task + self.offset


def _factory(offset: int = 0):
    return _Square(offset)


def _collect(tasks, **kwargs):
    return list(run_tasks(tasks, functools.partial(_factory, 1), quiet=True, **kwargs))


def test_in_process_hand_case():
    assert _collect([3, 1, 2]) == [(0, 10), (1, 2), (2, 5)]
    assert _collect([]) == []


def test_pool_equals_in_process_in_task_order():
    tasks = list(range(20))
    assert _collect(tasks, jobs=2) == _collect(tasks) == [(i, i * i + 1) for i in tasks]


@pytest.mark.parametrize("jobs", [1, 2])
def test_failures_are_retried_then_reported(tmp_path, jobs):
    flaky = ("flaky", str(tmp_path / f"marker{jobs}"))
    got = _collect([2, "boom", flaky, 3], jobs=jobs, retries=1)
    assert [i for i, _ in got] == [0, 1, 2, 3]
    assert got[0][1] == 5 and got[2][1] == "recovered" and got[3][1] == 10
    fail = got[1][1]
    assert isinstance(fail, TaskFailure)
    assert (fail.index, fail.task, fail.attempts) == (1, "'boom'", 2)
    assert fail.error == "ValueError: bad task"  # one line
    assert failures_report([fail]) == "task 1 ('boom') failed 2×: ValueError: bad task"
    no_retry = _collect(["boom"], jobs=jobs, retries=0)
    assert no_retry[0][1].attempts == 1


@pytest.mark.parametrize("kwargs, match", [
    ({"jobs": 0}, "jobs must be an integer ≥ 1"),
    ({"retries": -1}, "retries must be an integer ≥ 0"),
])
def test_bad_settings(kwargs, match):
    with pytest.raises(ValueError, match=match):
        _collect([1], **kwargs)


@pytest.mark.slow
def test_ray_equals_the_pool_and_reports_failures(tmp_path):
    pytest.importorskip("ray", reason="Ray is an extra: pip install -e '.[ray]'")
    tasks = [*range(12), "boom", ("flaky", str(tmp_path / "m"))]
    got = _collect(tasks, jobs=2, ray=True, retries=1)
    want = _collect(tasks[:12], jobs=2)
    assert got[:12] == want
    assert isinstance(got[12][1], TaskFailure) and got[12][1].attempts == 2
    assert got[13] == (13, "recovered")
