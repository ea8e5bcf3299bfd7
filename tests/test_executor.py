"""Trials as independent jobs: the same seeds give the same rows on every executor."""

import dataclasses
import os
import subprocess
import sys
import time

import pytest

from goalgebra.experiments.executor import run_jobs
from goalgebra.experiments.serial import PRESETS, trial_job

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TINY = dataclasses.replace(PRESETS["best"], trials=2, tasks=1)

pytestmark = pytest.mark.slow  # learning runs, kills and resumes, worker pools


def rows(executor, **kw):
    jobs = [(TINY, i, "exact", None) for i in range(2)]
    done = dict(run_jobs(trial_job, jobs, executor, **kw))
    return [{k: v for k, v in done[i].items() if k != "wall_s"} for i in range(2)]


@pytest.fixture(scope="module")
def inline_rows():
    return rows("inline")


def test_the_process_pool_gives_the_rows_of_this_process(inline_rows):
    assert rows("process", workers=2) == inline_rows
    assert inline_rows[0]["seed"] != inline_rows[1]["seed"]


def test_a_local_ray_gives_the_rows_of_this_process(inline_rows):
    pytest.importorskip("ray", reason="Ray is not installed (pip install 'goalgebra[ray]')")
    assert rows("ray", workers=2) == inline_rows


@pytest.mark.parametrize("executor", ["inline", "process"])
def test_a_job_not_admitted_at_its_turn_never_starts(executor):
    """One worker, a deadline 0.9 s in: the first job (1 s) is admitted, the next two are
    asked only when it ends, too late. Asked all at once, up front, all three would run."""
    start, asked = time.perf_counter(), []

    def admit(i: int) -> bool:
        asked.append(i)
        return time.perf_counter() - start < 0.9
    done = dict(run_jobs(time.sleep, [(1.0,), (0.0,), (0.0,)], executor, workers=1,
                         admit=admit))
    assert done == {0: None} and asked == [0, 1, 2]


@pytest.mark.parametrize("executor,order", [("inline", [0, 1, 2]), ("process", [0, 2, 1])])
def test_a_job_waits_for_the_job_that_makes_its_inputs(executor, order):
    """Job 1 reads what job 0 makes: it starts only once job 0 is yielded (on one worker job 2
    goes before it, taken as job 0 ends); job 3 is never ready and never starts. With job 0
    the last one running, the pool must still start job 1 once job 0 is filed."""
    def run(jobs: list) -> list[int]:
        made, seen = set(), []

        def ready(i: int) -> bool:
            return i != 3 and (i != 1 or 0 in made)
        for i, _ in run_jobs(time.sleep, jobs, executor, workers=1, ready=ready):
            seen.append(i)
            made.add(i)
        return seen
    assert run([(0.0,)] * 4) == order
    assert run([(0.0,)] * 2) == [0, 1]


def test_an_unknown_executor_is_refused():
    with pytest.raises(ValueError, match="executor must be one of"):
        list(run_jobs(trial_job, [(TINY, 0, "exact", None)], "threads"))


def sleep_after_writing_pid(folder: str) -> None:
    """A job that says which process runs it, then outlives any test."""
    import os
    import time

    with open(os.path.join(folder, "pid.tmp"), "w") as f:
        f.write(str(os.getpid()))
    os.replace(os.path.join(folder, "pid.tmp"), os.path.join(folder, "pid"))
    time.sleep(120)


def _running(pid: int) -> bool:
    """Alive and not a zombie (this container's init may never reap an orphan)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads /proc to see the worker")
def test_pool_workers_end_when_their_parent_is_killed(tmp_path):
    script = ("from goalgebra.experiments.executor import run_jobs\n"
              "from tests.test_executor import sleep_after_writing_pid\n"
              f"list(run_jobs(sleep_after_writing_pid, [({str(tmp_path)!r},)], workers=1))\n")
    parent = subprocess.Popen([sys.executable, "-c", script], cwd=REPO)
    pid_file = tmp_path / "pid"
    for _ in range(600):  # the spawned worker imports torch first: seconds
        if pid_file.exists():
            break
        time.sleep(0.1)
    worker = int(pid_file.read_text())
    assert _running(worker)
    parent.kill()  # SIGKILL: no clean-up in the parent at all
    parent.wait()
    for _ in range(100):
        if not _running(worker):
            break
        time.sleep(0.1)
    assert not _running(worker)
