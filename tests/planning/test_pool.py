"""The local process pool: an interrupted run stops its workers (none is left running a task, or orphaned waiting on
a pipe, after the caller has gone)."""

import multiprocessing as mp
import time

import pytest

from deburr.planning.pool import run_tasks


def _task(spec: dict) -> dict:
    time.sleep(spec["sleep"])
    return {"id": spec["id"]}


def test_interrupt_stops_the_workers():
    got = []

    def on_result(r):
        got.append(r["id"])
        raise KeyboardInterrupt  # as Ctrl-C while the other worker is in a long task

    t0 = time.perf_counter()
    with pytest.raises(KeyboardInterrupt):
        run_tasks(_task, iter(range(4)), lambda i: {"id": i, "sleep": 0.2 if i == 0 else 30.0}, 2, lambda: 4, on_result)
    assert got == [0]
    assert time.perf_counter() - t0 < 15.0  # did not wait for the 30 s task
    deadline = time.perf_counter() + 5.0
    while mp.active_children() and time.perf_counter() < deadline:
        time.sleep(0.05)
    assert not mp.active_children()


def test_all_results_come_back():
    got = []
    run_tasks(_task, iter(range(5)), lambda i: {"id": i, "sleep": 0.0}, 2, lambda: 5 - len(got),
              lambda r: got.append(r["id"]))
    assert sorted(got) == [0, 1, 2, 3, 4]


def test_sigterm_stops_the_workers_as_an_interrupt_does():
    """``kill`` of a command (SIGTERM) goes the way of Ctrl-C: the pool's workers are stopped with it (before, they
    ran on orphaned after the main process had gone)."""
    import os
    import signal

    from deburr.cli import sigterm_as_interrupt

    def on_result(r):
        os.kill(os.getpid(), signal.SIGTERM)  # as `kill PID` while the other worker is in a long task

    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(KeyboardInterrupt), sigterm_as_interrupt():
        run_tasks(_task, iter(range(4)), lambda i: {"id": i, "sleep": 0.2 if i == 0 else 30.0}, 2, lambda: 4, on_result)
    assert signal.getsignal(signal.SIGTERM) is before
    deadline = time.perf_counter() + 5.0
    while mp.active_children() and time.perf_counter() < deadline:
        time.sleep(0.05)
    assert not mp.active_children()
