"""The generic worker pool (render/pool.py): setup from shared arrays, one job protocol with a shared
chunk counter, put, and failures that close the pool instead of hanging it."""

import multiprocessing
import os
import time

import numpy as np
import pytest
import torch
from threadpoolctl import threadpool_info

from hebbvision.render.pool import WorkerPool, WorkersNotReady, next_chunk


def _setup(a: np.ndarray, b: np.ndarray, scale: float = 1.0) -> dict:
    return {"total": float(a.sum() + b.sum()) * scale, "pid": os.getpid()}


def _take_chunks(state, buf, counter, n_chunks: int):
    """Claim chunks off the counter; write each chunk's claimer into the shared block."""
    owner = np.ndarray((n_chunks,), np.int64, buffer=buf)
    mine = []
    while (k := next_chunk(counter)) < n_chunks:
        owner[k] = state["pid"]
        mine.append(k)
    return state["total"], state.get("key"), mine


def _fail(state, buf, counter):
    raise ValueError("boom")


def _hang_first(a: np.ndarray, b: np.ndarray, marker: str = "") -> dict:
    """The first worker to start never becomes ready (marker created atomically); the others do."""
    if not marker:
        time.sleep(3600)
    try:
        os.close(os.open(marker, os.O_CREAT | os.O_EXCL))
    except FileExistsError:
        return _setup(a, b)
    time.sleep(3600)
    return {}


@pytest.fixture
def pool():
    arrays = {"a": np.arange(5, dtype=np.float32), "b": np.ones((2, 3), np.int32)}
    p = WorkerPool(_setup, arrays, 2, options={"scale": 2.0}, timeout=20.0, name="test-pool")
    yield p
    p.close()


def test_every_process_runs_the_job_and_the_chunks_are_shared_out(pool):
    pool.put("key", "value")
    buf = pool.block("owners", 8 * 64)
    results = pool.run(_take_chunks, "owners", 64, local={"total": -1.0, "pid": os.getpid()})
    assert results[0][0] == -1.0  # this process's own state
    assert [r[:2] for r in results[1:]] == [(32.0, "value")] * 2  # (0+..+4 + 6) * 2, and the put value
    claimed = sorted(k for _, _, mine in results for k in mine)
    assert claimed == list(range(64))  # every chunk exactly once
    owners = np.ndarray((64,), np.int64, buffer=buf)
    assert set(owners) <= {os.getpid(), *(p.pid for p in pool.procs)}
    del owners
    # a grown block reaches the workers under its new name
    pool.block("owners", 8 * 5000)
    assert sorted(k for r in pool.run(_take_chunks, "owners", 5000)[1:] for k in r[2]) == list(range(5000))


def test_alongside_runs_once_here_while_the_workers_take_the_chunks(pool):
    buf = pool.block("owners", 8 * 64)
    calls = []

    def alongside():  # the workers have the job already: they claim chunks while this runs
        calls.append(os.getpid())
        # on one core: the workers have the others
        assert torch.get_num_threads() == 1
        assert {p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"} <= {1}
        deadline = time.monotonic() + 10
        while pool.counter.value < 64 and time.monotonic() < deadline:
            time.sleep(0.01)

    here = {"total": -1.0, "pid": os.getpid()}
    threads = torch.get_num_threads()
    results = pool.run(_take_chunks, "owners", 64, local=here, alongside=alongside)
    assert calls == [os.getpid()] and torch.get_num_threads() == threads  # and back
    assert results[0][2] == []  # nothing was left for this process after its other work
    assert sorted(k for r in results[1:] for k in r[2]) == list(range(64))
    del buf
    with pytest.raises(ZeroDivisionError):
        pool.run(_take_chunks, "owners", 64, alongside=lambda: 1 / 0)
    assert pool.closed  # its workers were mid-job: the pool is not reused


def test_a_failing_job_raises_and_closes_the_pool(pool):
    with pytest.raises(RuntimeError, match=r"test-pool: worker . failed:(.|\n)*ValueError: boom"):
        pool.run(_fail, None)
    assert pool.closed and multiprocessing.active_children() == []
    pool.close()  # idempotent


def test_a_worker_that_never_starts_is_replaced_once(tmp_path):
    arrays = {"a": np.arange(5, dtype=np.float32), "b": np.ones((2, 3), np.int32)}
    with_marker = {"marker": str(tmp_path / "started")}
    p = WorkerPool(_hang_first, arrays, 2, options=with_marker, timeout=3.0, name="test-pool")
    try:
        assert [r[0] for r in p.run(_take_chunks, None, 0)[1:]] == [16.0, 16.0]  # both workers serve
        assert sorted(c.pid for c in multiprocessing.active_children()) == sorted(q.pid for q in p.procs)
    finally:
        p.close()
    with pytest.raises(WorkersNotReady, match=r"test-pool: workers \[0, 1\] gave no 'ready' within 1 s"):
        WorkerPool(_hang_first, arrays, 2, timeout=1.0, name="test-pool")  # every start hangs
    assert multiprocessing.active_children() == []
