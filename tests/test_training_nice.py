"""Training workers yield the CPU: their niceness (and their session's autogroup's) is
above the kernel's, so pages being answered and the browsers come first."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import pytest
from conftest import synthetic_log, to_real_csv

from avpviz import dataset
from avpviz.server import process, training_worker


def _stat_of(proc: Path) -> list[str]:
    return (proc / "stat").read_text().rsplit(")", 1)[1].split()


def _stat(pid: int) -> list[str]:
    return _stat_of(Path(f"/proc/{pid}"))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc")
@pytest.mark.slow
def test_a_training_worker_is_nicer_than_its_kernel_and_in_its_own_session(tmp_path, monkeypatch):
    monkeypatch.setenv("AVPVIZ_TRAINING_NICE", str(training_worker.TRAINING_NICE))  # the default
    to_real_csv(synthetic_log(600, seed=1, label=0), tmp_path / "normal.csv")
    to_real_csv(synthetic_log(600, seed=2, label=1), tmp_path / "attack.csv")
    data = dataset.Dataset().load(tmp_path / "normal.csv").load(tmp_path / "attack.csv")
    run = training_worker.TrainingRun(data, models=["nb"], cache=False)
    try:
        pid = run.worker.pid
        here = _stat(os.getpid())
        want = min(19, int(here[16]) + training_worker.TRAINING_NICE)
        deadline = time.monotonic() + 120  # the worker's interpreter starts, then yields
        while int(_stat(pid)[16]) != want:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        worker = _stat(pid)
        # fields after the name: state ppid pgrp session ...; nice is the 17th
        assert int(worker[16]) > int(here[16])
        assert worker[3] != here[3]  # its own session: its own autogroup
        for task in Path(f"/proc/{pid}/task").iterdir():  # every thread, BLAS's too
            assert int(_stat_of(task)[16]) == want
        group = Path(f"/proc/{pid}/autogroup")
        if Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip() == "1":
            assert group.read_text().split()[-1] == str(want)
    finally:
        run.stop()
        run.close()


def test_the_niceness_is_configurable_and_bounded(monkeypatch):
    monkeypatch.setenv("AVPVIZ_TRAINING_NICE", "0")
    assert training_worker.training_nice() == 0
    monkeypatch.setenv("AVPVIZ_TRAINING_NICE", "40")
    assert training_worker.training_nice() == 19
    monkeypatch.setenv("AVPVIZ_TRAINING_NICE", "soon")
    assert training_worker.training_nice() == training_worker.TRAINING_NICE
    monkeypatch.delenv("AVPVIZ_TRAINING_NICE")
    assert training_worker.training_nice() == training_worker.TRAINING_NICE > 0
    # 0: nothing changes (no new session either)
    assert process.lower_priority(0) == os.getpriority(os.PRIO_PROCESS, 0)
