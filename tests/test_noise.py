"""Held exploration noise (``noise_hold``): each stream's Gaussian draw kept for that many env steps, redrawn
at its episode starts, in batched acting and in the actors of a pool."""

import dataclasses

import gymnasium as gym
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_ald import VMPO
from sb3_ald.actor import ActorLoop, ActorSpec
from sb3_ald.distributions import DiagGaussian
from sb3_ald.noise import HeldNoise
from sb3_ald.policies import LstmPolicy

HOLD = 4


class _Every(BaseCallback):
    def _on_step(self) -> bool:
        return True


def standard_noise(actions: th.Tensor, logits: th.Tensor) -> th.Tensor:
    """The standard-normal draw behind each action of a 1-d Gaussian: (a - mean) / std."""
    mean, log_std = logits[..., :1], logits[..., 1:]
    return ((actions - mean) * th.exp(-log_std))[..., 0]


def same(a: th.Tensor, b: th.Tensor) -> bool:
    """One draw recovered twice from actions (float rounding apart); two draws differ by far more."""
    return th.allclose(a, b, rtol=0, atol=1e-5)


def test_each_streams_draw_is_held_and_redrawn_at_its_episode_start():
    noise = HeldNoise(3, DiagGaussian(2))
    starts = [None, None, None, None, th.tensor([0.0, 1.0]), None, None, None]
    draws = [noise.next((2, 2), start, th.device("cpu")).clone() for start in starts]
    for t in (1, 2, 4, 5):  # stream 0: held over steps 0-2, 3-5, redrawn at 3 and 6
        assert th.equal(draws[t][0], draws[t - 1][0])
    for t in (3, 6):
        assert not th.equal(draws[t][0], draws[t - 1][0])
    # stream 1 begins an episode at step 4: a fresh draw, held for 3 steps from there
    assert not th.equal(draws[4][1], draws[3][1])
    assert th.equal(draws[5][1], draws[4][1]) and th.equal(draws[6][1], draws[4][1])
    assert not th.equal(draws[7][1], draws[6][1])


def test_batched_acting_holds_each_envs_noise_for_noise_hold_steps():
    env = DummyVecEnv([lambda: gym.make("Pendulum-v1")] * 2)
    model = VMPO("LstmPolicy", env, n_steps=12, batch_size=2, seed=0, noise_hold=HOLD)
    model.learn(0)  # SB3's setup: the envs' first observations
    callback = _Every()
    callback.init_callback(model)
    batch = model.acting.collect(model, callback, 12)
    assert batch is not None
    eps = standard_noise(batch.actions, batch.behaviour_logits)  # [T, envs]
    for t in range(1, 12):
        assert same(eps[t], eps[t - 1]) == (t % HOLD != 0), t
    assert not same(eps[:, 0], eps[:, 1])  # each env its own draws
    model.close()


def test_an_actor_holds_its_noise_and_draws_afresh_when_its_episode_starts():
    env = gym.make("Pendulum-v1")
    short = dataclasses.replace(gym.spec("Pendulum-v1"), max_episode_steps=6)  # an episode starts at step 6
    spec = ActorSpec(
        short, LstmPolicy, {}, env.observation_space, env.action_space, n_steps=12, noise_hold=HOLD
    )
    trajectory = ActorLoop(spec, actor_id=0, seed=0).rollout()
    eps = standard_noise(th.as_tensor(trajectory.actions), th.as_tensor(trajectory.behaviour_logits))
    redrawn = {t for t in range(1, 12) if not same(eps[t], eps[t - 1])}
    assert redrawn == {4, 6, 10}, redrawn  # every 4 steps, and afresh at the episode start (step 6)


def test_a_fresh_draw_each_step_is_the_default():
    env = DummyVecEnv([lambda: gym.make("Pendulum-v1")])
    model = VMPO("LstmPolicy", env, n_steps=8, batch_size=1, seed=0)
    assert model.noise_hold == 1
    model.learn(0)
    callback = _Every()
    callback.init_callback(model)
    batch = model.acting.collect(model, callback, 8)
    assert batch is not None
    eps = standard_noise(batch.actions, batch.behaviour_logits)[:, 0]
    assert not any(same(eps[t], eps[t - 1]) for t in range(1, 8))
    model.close()


def test_a_saved_noise_hold_reaches_the_actor_processes_of_the_loaded_model(tmp_path):
    VMPO("LstmPolicy", "Pendulum-v1", n_envs=1, vec_env_cls=DummyVecEnv, noise_hold=HOLD).save(tmp_path / "m")
    model = VMPO.load(tmp_path / "m", env=gym.make("Pendulum-v1"), actors="processes", n_envs=1, n_steps=12,
                      batch_size=1, async_learner=False, seed=0)  # fmt: skip
    assert model.noise_hold == HOLD
    batches = []
    model.runner.sinks.append(batches.append)
    model.learn(24)
    for batch in batches:
        eps = standard_noise(batch.actions, batch.behaviour_logits)[:, 0]
        redrawn = [t for t in range(1, 12) if not same(eps[t], eps[t - 1])]
        assert redrawn == [4, 8], redrawn  # 12 steps: a whole number of holds
    assert batches
    model.close()


@pytest.mark.parametrize(
    ("env_id", "noise_hold", "match"),
    [
        ("CartPole-v1", 2, r"noise_hold holds a Gaussian's noise, for Box actions; .* Categorical"),
        ("Pendulum-v1", 0, r"noise_hold must be an integer >= 1, got 0"),
        ("Pendulum-v1", 2.0, r"noise_hold must be an integer >= 1, got 2.0"),
    ],
)
def test_a_noise_hold_that_cannot_apply_is_refused_naming_it(env_id, noise_hold, match):
    with pytest.raises(ValueError, match=match):
        VMPO("LstmPolicy", env_id, n_envs=1, vec_env_cls=DummyVecEnv, noise_hold=noise_hold)
