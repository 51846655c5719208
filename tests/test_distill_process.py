"""Distillation in a process of its own (``distill_in="process"``): what it computes, its pacing, faults."""

import os
import signal

import pytest
import torch as th
from helpers import Interrupt, children, worker_threads
from stable_baselines3.common.callbacks import BaseCallback
from test_ald import make_ald, params, small_batch

from sb3_ald.buffers import ReplayBuffer
from sb3_ald.distill import DistillError
from sb3_ald.sync import Pacer


@pytest.mark.parametrize("learner_objective", ["vmpo", "ppo"])
@pytest.mark.parametrize("actor_update_interval", [1, 2, 3])
def test_a_distill_process_computes_what_distilling_inline_does(actor_update_interval, learner_objective):
    """The child takes each update's whole share (its steps due to publish waiting for the learner's PopArt
    statistics), on the samples inline distilling would draw, and the caller counts them and publishes the
    snapshots it hands back: bit for bit inline's, the acting copy's publishes included."""
    runs = []
    for kwargs in ({"n_distill_workers": 0}, {"n_distill_workers": 1, "distill_in": "process"}):
        model = make_ald(
            async_learner=False, target_dprl=2.0, actor_update_interval=actor_update_interval,
            torch_threads=1, learner_objective=learner_objective, n_minibatches=2, **kwargs,
        )  # fmt: skip
        model.learn(512)
        actor = {k: v.clone() for k, v in model.policy.state_dict().items()}
        runs.append((actor, params(model.learner), model.distillation.distiller.steps, model.acting_version))
        assert children() == [] and worker_threads() == []
    (actor_inline, learner_inline, steps_inline, version_inline), (actor, learner, steps, version) = runs
    assert steps == steps_inline > 0 and version == version_inline > 0
    assert model.distillation.process.steps_run == steps  # none was left to distill after an update
    th.testing.assert_close(actor, actor_inline, rtol=0, atol=0)
    th.testing.assert_close(learner, learner_inline, rtol=0, atol=0)


def test_with_a_learner_thread_the_process_holds_the_dprl_and_saves_wait_for_its_steps(tmp_path):
    class SaveWhileLearning(BaseCallback):
        def _on_step(self) -> bool:
            return True

        def _on_rollout_end(self) -> None:
            self.model.save(tmp_path / f"model_{self.num_timesteps}")

    model = make_ald(async_learner=True, n_distill_workers=1, distill_in="process", target_dprl=2.0)
    model.learn(1024, callback=SaveWhileLearning())
    assert model.distillation.dprl >= 2.0 and model.distillation.distiller.steps > 0
    assert children() == [] and worker_threads() == []
    assert len(list(tmp_path.glob("model_*.zip"))) > 0


def test_a_killed_distill_process_stops_training_with_its_exit_code():
    class KillTheChild(BaseCallback):
        def _on_step(self) -> bool:
            process = self.model.distillation.process
            if self.num_timesteps > 200 and process.pid is not None:
                os.kill(process.pid, signal.SIGKILL)
            return True

    model = make_ald(async_learner=False, n_distill_workers=1, distill_in="process")
    with pytest.raises(DistillError, match="exit code -9"):
        model.learn(100_000, callback=KillTheChild())
    assert children() == [] and worker_threads() == []


def test_ctrl_c_and_close_leave_no_distill_process():
    model = make_ald(async_learner=True, n_distill_workers=1, distill_in="process")
    with pytest.raises(KeyboardInterrupt):
        model.learn(100_000, callback=Interrupt(after=150))
    assert children() == [] and worker_threads() == []
    model.learn(256)  # and the next learn() starts a new one
    model.close()
    assert children() == []


def test_the_replay_hands_out_the_indices_it_samples_and_its_ring_in_shared_memory():
    replay, twin = ReplayBuffer(capacity=8, seed=3), ReplayBuffer(capacity=8, seed=3)
    assert replay.sample_index(2) is None and replay.shared_storage() is None
    for tag in range(3):
        replay.add(small_batch(4, float(tag)))
        twin.add(small_batch(4, float(tag)))
    ring = replay.shared_storage()
    assert ring.target_values.is_shared() and ring.initial_state[0].is_shared()
    for _ in range(3):
        index = replay.sample_index(5)
        sample, drawn = ring.select(index), twin.sample(5)
        for mine, theirs in zip((*sample[:2], *sample[3:]), (*drawn[:2], *drawn[3:]), strict=True):
            th.testing.assert_close(mine, theirs, rtol=0, atol=0)
    replay.add(small_batch(4, 9.0))
    assert (ring.target_values == 9.0).any(), "adds write into the shared ring in place"


def test_steps_behind_counts_the_steps_until_the_target_holds():
    pacer = Pacer(2.5)
    assert pacer.steps_behind(10) == 0  # nothing learned yet
    pacer.add_learned(16)  # target: 40 agent steps distilled
    assert pacer.steps_behind(10) == 4
    pacer.add_distilled(25)
    assert pacer.steps_behind(10) == 2  # 35 is still short of 40, 45 is not
    pacer.add_distilled(15)
    assert pacer.steps_behind(10) == 0 and not pacer.distill_behind()
    assert Pacer(None).steps_behind(10) == 0
