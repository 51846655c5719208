"""The learner loop's time accounting: working, starved of data, and paced by other workers."""

import time

import torch as th

from sb3_ald.buffers import TrajectoryBatch
from sb3_ald.learner import Learner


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


def test_the_learner_counts_time_without_data_apart_from_work_and_pacing():
    learner = Learner(
        prepare=lambda r: r,
        update=lambda batch: time.sleep(0.05),
        batch_size=2,
        queue_size=2,
        after_update=lambda: time.sleep(0.1),
    )
    learner.start()
    try:
        time.sleep(0.3)  # nothing to learn from yet
        learner.put(rollout())
        time.sleep(0.3)
    finally:
        learner.stop()
    assert learner.work.total_items == 6
    assert 0.04 < learner.work.total_seconds < 0.1
    assert 0.09 < learner.paced.total_seconds < 0.2
    # the rest of the 0.6 s the thread ran, it waited on an empty queue
    assert 0.4 < learner.starved.total_seconds < 0.65
