"""flows/settings.py: how many threads torch gets."""
from __future__ import annotations

import os

from flows.settings import torch_threads


def test_omp_num_threads_limits_torch_and_parallel_tasks_split_it(monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "6")
    assert [torch_threads(), torch_threads(2), torch_threads(4), torch_threads(8)] == [6, 3, 1, 1]


def test_without_a_limit_every_cpu_of_the_process_is_used(monkeypatch):
    cpus = len(os.sched_getaffinity(0))
    for unset in (None, "", "0", "four"):  # unset, empty or not a positive count: no limit
        if unset is None:
            monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
        else:
            monkeypatch.setenv("OMP_NUM_THREADS", unset)
        assert torch_threads() == cpus and torch_threads(cpus) == 1 and torch_threads(0) == cpus, unset
