"""The learner loop's time accounting: working, starved of data, and paced by other workers."""

import threading
import time

import torch as th

from sb3_ald.buffers import TrajectoryBatch
from sb3_ald.learning.loop import LearnerLoop

DEADLINE_S = 10.0


def rollout(n_trajectories: int = 2, steps: int = 3) -> TrajectoryBatch:
    zeros = th.zeros(steps, n_trajectories)
    return TrajectoryBatch(
        observations=th.zeros(steps + 1, n_trajectories, 1),
        episode_starts=th.zeros(steps + 1, n_trajectories),
        actions=zeros.long(),
        rewards=zeros,
        terminations=zeros.bool(),
        truncations=zeros.bool(),
        truncation_values=zeros,
        final_observations=th.zeros(steps, n_trajectories, 1),
        behaviour_logits=th.zeros(steps, n_trajectories, 2),
        initial_state=None,
        env_ids=th.arange(n_trajectories),
    )


class FakeClock:
    """Time that moves only when the test's work says so."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_work_and_pacing_are_counted_apart():
    clock = FakeClock()

    def update(batch):
        clock.now += 5.0

    def after_update():
        clock.now += 10.0

    learner = LearnerLoop(
        lambda r: r, update, batch_size=2, queue_size=2, after_update=after_update, clock=clock
    )
    learner.feed(rollout())
    learner.feed(rollout())
    assert learner.work.total_items == 12
    assert learner.work.total_seconds == 10.0  # two updates, the runner pass took no time
    assert learner.paced.total_seconds == 20.0


def test_waiting_for_data_counts_as_starved_not_as_work():
    learner = LearnerLoop(lambda r: r, lambda batch: None, batch_size=2, queue_size=2)
    learner.start()
    try:
        deadline = time.monotonic() + DEADLINE_S
        while learner.starved.total_seconds == 0.0 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert learner.starved.total_seconds > 0.0 and learner.work.total_seconds == 0.0
        learner.put(rollout())
        learner.drain()
        assert learner.work.total_items == 6
    finally:
        learner.stop()


def test_drain_waits_for_every_queued_rollout():
    release = threading.Event()
    learner = LearnerLoop(lambda r: r, lambda batch: release.wait(DEADLINE_S), batch_size=2, queue_size=4)
    learner.start()
    try:
        for _ in range(3):
            learner.put(rollout())
        release.set()
        learner.drain()
        assert learner.work.total_items == 18
    finally:
        learner.stop()
