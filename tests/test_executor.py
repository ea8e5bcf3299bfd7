"""Trials as independent jobs: the same seeds give the same rows on every executor."""

import dataclasses

import pytest

from goalgebra.executor import run_jobs
from goalgebra.serial import PRESETS, trial_job

TINY = dataclasses.replace(PRESETS["best"], trials=2, tasks=1)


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


def test_an_unknown_executor_is_refused():
    with pytest.raises(ValueError, match="executor must be one of"):
        list(run_jobs(trial_job, [(TINY, 0, "exact", None)], "threads"))
