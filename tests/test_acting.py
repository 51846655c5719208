"""The acting sources through their one interface: batched acting over a VecEnv and the actor pool."""

import gymnasium as gym
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import DummyVecEnv

import envs  # noqa: F401  (registers the paper's envs)
from sb3_ald import VMPO
from sb3_ald.acting import Acting, PoolActing, VecEnvActing, main_env, make_acting
from sb3_ald.channel import ParameterChannel
from sb3_ald.stats import MetricMeans

ENV = "IMaze-9-v0"


def _no_spec(env):
    pytest.fail("a source asked for the actors' spec before it started")


def _source(actors: str, model: VMPO) -> Acting:
    channel, check = ParameterChannel(), lambda: None
    return make_acting(actors, model.acting_policy, model.device, channel, check, _no_spec, 0, 0)


@pytest.mark.parametrize(("actors", "kind"), [("vecenv", VecEnvActing), ("processes", PoolActing)])
def test_the_factory_makes_the_source_actors_names(actors, kind):
    model = VMPO("LstmPolicy", ENV, n_envs=2, n_steps=4, batch_size=2, vec_env_cls=DummyVecEnv, seed=0)
    source = _source(actors, model)
    assert isinstance(source, kind)
    # a VecEnv's envs or the pool's actors: the streams the runner keeps a memory for
    assert source.n_streams(model.env, n_actors=3) == (2 if actors == "vecenv" else 3)
    model.close()


class _StopAt(BaseCallback):
    def __init__(self, steps: int) -> None:
        super().__init__()
        self.steps = steps

    def _on_step(self) -> bool:
        return self.n_calls < self.steps


def test_batched_acting_collects_a_batch_counts_its_steps_and_logs_its_rate():
    model = VMPO("LstmPolicy", ENV, n_envs=2, n_steps=5, batch_size=2, vec_env_cls=DummyVecEnv, seed=0)
    model.learn(0)  # SB3's setup: the envs' first observations
    callback = _StopAt(100)
    callback.init_callback(model)
    batch = model.acting.collect(model, callback, 5)
    assert batch is not None and batch.n_steps == 5 and batch.n_trajectories == 2
    assert model.num_timesteps == 10 and callback.n_calls == 5
    logger = Logger(None, [])
    model.acting.record(logger)
    assert logger.name_to_value["time/actor_sps"] > 0
    # a callback that stops training stops the rollout: no batch
    stopping = _StopAt(2)
    stopping.init_callback(model)
    assert model.acting.collect(model, stopping, 5) is None
    model.close()


def test_batched_acting_carries_its_recurrent_state_through_a_resume_state():
    model = VMPO("LstmPolicy", ENV, n_envs=2, n_steps=4, batch_size=2, vec_env_cls=DummyVecEnv, seed=0)
    model.learn(8)
    state = model.acting.state_dict()
    fresh = _source("vecenv", model)
    fresh.load_state_dict(state)
    th.testing.assert_close(fresh.state, model.acting.state, rtol=0, atol=0)
    model.close()


def test_the_pool_source_starts_collects_and_stops_its_actors():
    model = VMPO("LstmPolicy", ENV, actors="processes", n_envs=2, n_steps=4, batch_size=2, seed=0)
    source = model.acting
    assert isinstance(source, PoolActing) and source.pool is None  # no actors outside learn()
    model.learn(16)
    assert source.pool is None  # stopped with learn()
    assert source.time.total_items >= 16
    model.close()


def test_main_env_leaves_one_env_in_the_main_process_for_a_pool():
    env = DummyVecEnv([lambda: gym.make(ENV)] * 3)
    assert main_env("vecenv", env, 2, 0) == (env, 2)
    kept, n_actors = main_env("processes", env, 2, 0)
    assert n_actors == 3 and kept.num_envs == 1  # as many actors as the VecEnv's envs
    env.close()
    kept.close()


def test_metric_listeners_receive_every_record_not_only_the_means():
    stats = MetricMeans()
    seen: list[dict[str, float]] = []
    stats.listeners.append(seen.append)
    stats.record({"loss": 1.0})
    stats.record({"loss": 3.0})
    assert seen == [{"loss": 1.0}, {"loss": 3.0}]
    assert stats.pop() == {"loss": 2.0}
