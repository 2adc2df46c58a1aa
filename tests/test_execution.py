"""Execution settings: checked when made; the shared BLAS limit is left as it was found."""

import threading

import numpy as np
import pytest
from threadpoolctl import threadpool_info

from blurmap import Execution, PSFBank, identify
from blurmap.execution import blas_limit, blas_threads


def blas_counts():
    return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]


@pytest.mark.parametrize(("kwargs", "error", "message"), [
    ({"workers": 0}, ValueError, "workers must be at least 1"),
    ({"workers": True}, TypeError, "workers must be an int"),
    ({"dtype": "float16"}, ValueError, "dtype must be one of"),
    ({"projection": "gpu"}, ValueError, "projection must be one of"),
    ({"chunk_size": 0}, ValueError, "chunk_size must be at least 1"),
    ({"progress": 1}, TypeError, "progress must be a bool"),
])
def test_bad_settings_are_rejected_when_made(kwargs, error, message):
    with pytest.raises(error, match=message):
        Execution(**kwargs)


def test_default_workers_follow_the_patch_size():
    assert Execution().workers_for((1, 61)) == 1
    assert Execution().workers_for((25, 25)) == blas_threads()
    assert Execution(workers=3).workers_for((1, 61)) == 3


def test_overlapping_limits_restore_the_original_count_once_all_have_left():
    before = blas_counts()
    first, second = blas_limit(1), blas_limit(1)
    first.__enter__()
    second.__enter__()
    first.__exit__(None, None, None)
    assert all(n == 1 for n in blas_counts())  # the second job still runs
    second.__exit__(None, None, None)
    assert blas_counts() == before


def test_jobs_run_from_several_threads_leave_blas_as_they_found_it():
    before = blas_counts()
    image = np.random.default_rng(0).random((60, 80))
    bank = PSFBank.gaussian([1.0, 1.5])
    errors = []

    def job():
        try:
            for _ in range(3):
                identify(image, bank, patch=16, step=8, workers=2, cache=False)
        except Exception as err:  # noqa: BLE001 - reported below
            errors.append(err)

    threads = [threading.Thread(target=job) for _ in range(3)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert not errors and blas_counts() == before
