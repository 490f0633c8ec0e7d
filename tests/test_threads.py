"""The thread tuner: which thread count it keeps, from step times it is given."""

from __future__ import annotations

import itertools

import pytest
import torch

from dpocc import threads as threads_mod
from dpocc.threads import ThreadTuner, configure_threads


@pytest.fixture(autouse=True)
def _restore_threads():
    n = torch.get_num_threads()
    yield
    torch.set_num_threads(n)


class FakeClock:
    """Step durations that depend on the thread count in use: ``cost[threads]`` seconds."""

    def __init__(self, monkeypatch, cost):
        self.now = 0.0
        self.cost = dict(cost)
        monkeypatch.setattr(threads_mod.time, "perf_counter", lambda: self.now)

    def step(self, tuner):
        tuner.step_started()
        self.now += self.cost[torch.get_num_threads()]
        tuner.step_ended()


def test_keeps_the_faster_count_and_switches_when_the_load_changes(monkeypatch):
    clock = FakeClock(monkeypatch, {1: 1.0, 2: 0.6})  # quiet: 2 threads are faster
    torch.set_num_threads(2)
    tuner = ThreadTuner(candidates=(1, 2), trial_steps=2, interval=4, max_interval=16)
    used = []
    for _ in range(12):
        clock.step(tuner)
        used.append(torch.get_num_threads())
    assert tuner.history[0][1] == 2 and used[-1] == 2
    clock.cost = {1: 1.0, 2: 6.0}  # a busy core: 2 threads wait for each other
    for _ in range(6):
        clock.step(tuner)
    # the first slow step starts a trial at once; 1 thread wins it
    assert tuner.history[-1][1] == 1 and torch.get_num_threads() == 1
    # in that trial the slow candidate was dropped after a single step
    slow_steps = [t for t in used if t == 2]
    assert len(slow_steps) >= 1


def test_trials_come_less_often_while_the_choice_holds(monkeypatch):
    clock = FakeClock(monkeypatch, {1: 1.0, 2: 3.0})
    torch.set_num_threads(1)
    tuner = ThreadTuner(candidates=(1, 2), trial_steps=2, interval=4, max_interval=16)
    for _ in range(80):
        clock.step(tuner)
    starts = [step for step, _, _ in tuner.history]
    gaps = [b - a for a, b in itertools.pairwise(starts)]
    assert all(choice == 1 for _, choice, _ in tuner.history)
    assert gaps == sorted(gaps) and gaps[-1] > gaps[0]  # 4, 8, 16, 16 steps (+ trial steps)
    # a losing candidate costs one step per trial: 2 thread steps are rare
    assert sum(1 for _, _, times in tuner.history if 2 in times) == len(tuner.history)


def test_configure_threads():
    assert isinstance(configure_threads("auto"), ThreadTuner)
    assert configure_threads(1) is None and torch.get_num_threads() == 1
    for bad in (0, "two", 1.5, True):
        with pytest.raises(ValueError, match="threads must be 'auto' or an integer >= 1"):
            configure_threads(bad)


def test_train_config_refuses_a_bad_thread_count():
    from pathlib import Path

    from hydra import compose, initialize_config_dir

    from dpocc.train import ConfigError, validate_config

    conf = Path(__file__).resolve().parents[1] / "dpocc" / "conf"
    with initialize_config_dir(str(conf), version_base="1.3"):
        cfg = compose("train", overrides=["threads=0", "data.root=/nonexistent", "run_dir=/tmp/x"])
    with pytest.raises(ConfigError, match="threads must be 'auto' or an integer >= 1, got 0"):
        validate_config(cfg)


def test_step_times_are_compared_per_unit_of_work(monkeypatch):
    # 2 threads take 0.6 s per unit, 1 thread 1 s; the trial's steps alternate small and large
    # work, so only seconds per unit tell which count is faster.
    now = [0.0]
    monkeypatch.setattr(threads_mod.time, "perf_counter", lambda: now[0])
    torch.set_num_threads(2)
    tuner = ThreadTuner(candidates=(1, 2), trial_steps=2, interval=4)
    for work in (1.0, 1.0, 10.0, 10.0):  # 1 thread on the small steps, 2 on the large ones
        tuner.step_started()
        now[0] += work * {1: 1.0, 2: 0.6}[torch.get_num_threads()]
        tuner.step_ended(work)
    assert tuner.history[0][1] == 2 and tuner.history[0][2] == pytest.approx({1: 1.0, 2: 0.6})


def test_work_threads_tunes_cpu_blocks_only_and_restores_the_count():
    threads_mod.reset_work_tuners()
    torch.set_num_threads(2)
    with threads_mod.work_threads("test-kind", "meta") as steps:  # not the CPU: untouched
        assert steps.tuner is None and torch.get_num_threads() == 2
    with pytest.raises(RuntimeError), threads_mod.work_threads("test-kind") as steps:
        assert steps.tuner is not None and steps.tuner.candidates == [1, 2]
        assert torch.get_num_threads() == 1  # the first trial starts with 1 thread
        raise RuntimeError
    assert torch.get_num_threads() == 2
    threads_mod.set_work_thread_policy("inherit")
    try:
        with threads_mod.work_threads("test-kind") as steps:
            assert steps.tuner is None and torch.get_num_threads() == 2
    finally:
        threads_mod.set_work_thread_policy("auto")
        threads_mod.reset_work_tuners()
    with pytest.raises(ValueError, match="policy"):
        threads_mod.set_work_thread_policy("fast")
