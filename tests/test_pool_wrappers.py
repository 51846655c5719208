"""What an actor pool keeps of the env it is given: gymnasium wrappers and env kwargs reach the actors;
VecEnv wrappers cannot, so they are refused before any actor starts."""

import gymnasium as gym
import numpy as np
import pytest
from helpers import RECALL_ID, RecallEnv, ShiftReward, children
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack, VecMonitor, VecNormalize

import sb3_ald  # noqa: F401
from sb3_ald.vmpo import VMPO

REFUSED = r"actors='processes' cannot carry {} to the actor processes: use actors='vecenv'"


def make_vmpo(env, **kwargs) -> VMPO:
    kwargs = {"n_envs": 2, "n_steps": 8, "batch_size": 4, "seed": 0, "actors": "processes", **kwargs}
    return VMPO("LstmPolicy", env, **kwargs)


class Record(BaseCallback):
    """Keeps the rewards and the episode lengths of the trajectories the actors send."""

    def __init__(self) -> None:
        super().__init__()
        self.rewards: list[float] = []
        self.lengths: set[int] = set()

    def _on_step(self) -> bool:
        self.rewards.extend(self.locals["rewards"])
        self.lengths.update(info["episode"]["l"] for info in self.locals["infos"] if "episode" in info)
        return True


class PlainShift(gym.RewardWrapper):
    """A wrapper that does not record its arguments: gym.make cannot remake it from a spec."""

    def reward(self, reward: float) -> float:
        return reward + 1.0


@pytest.mark.parametrize("wrap", [VecNormalize, lambda env: VecFrameStack(env, 2)])
def test_vec_env_wrappers_are_refused_before_any_actor_starts(wrap):
    env = wrap(make_vec_env(RECALL_ID, n_envs=2))
    with pytest.raises(ValueError, match=REFUSED.format(type(env).__name__)):
        make_vmpo(env)
    model = make_vmpo(RECALL_ID)
    with pytest.raises(ValueError, match=REFUSED.format(type(env).__name__)):
        model.set_env(env)
    assert children() == []


def test_a_vec_env_wrapper_given_to_load_is_refused_when_learn_starts(tmp_path):
    make_vmpo(RECALL_ID).save(tmp_path / "vmpo")
    loaded = VMPO.load(tmp_path / "vmpo", env=VecNormalize(make_vec_env(RECALL_ID, n_envs=1)))
    with pytest.raises(ValueError, match=REFUSED.format("VecNormalize")):
        loaded.learn(100)
    assert children() == []


def test_vec_monitor_is_accepted():
    model = make_vmpo(VecMonitor(DummyVecEnv([lambda: gym.make(RECALL_ID)] * 3)))
    assert model.n_actors == 3


def test_gym_wrappers_and_env_kwargs_reach_the_actors():
    # episodes of RecallEnv last delay + 2 steps; ShiftReward adds 10 to every reward
    env = make_vec_env(
        RECALL_ID,
        n_envs=2,
        env_kwargs={"delay": 2},
        wrapper_class=ShiftReward,
        wrapper_kwargs={"shift": 10.0},
    )
    record = Record()
    make_vmpo(env).learn(64, callback=record)
    assert record.lengths == {4}
    assert min(record.rewards) >= 10.0 and np.isin(record.rewards, [10.0, 11.0]).all()
    assert children() == []


def test_env_kwargs_of_gym_make_reach_the_actors():
    record = Record()
    make_vmpo(gym.make(RECALL_ID, delay=1)).learn(64, callback=record)
    assert record.lengths == {3}


def test_a_wrapper_gym_make_cannot_remake_is_refused_with_its_name():
    env = make_vec_env(RECALL_ID, n_envs=1, wrapper_class=PlainShift)
    with pytest.raises(ValueError, match=r"PlainShift.*gymnasium\.utils\.RecordConstructorArgs"):
        make_vmpo(env)
    assert children() == []


def test_a_wrapper_the_registered_entry_point_applies_is_accepted():
    env_id = "sb3-ald-tests/PlainShiftRecall-v0"
    if env_id not in gym.registry:
        gym.register(env_id, entry_point=lambda **kwargs: PlainShift(RecallEnv(**kwargs)))
    assert make_vmpo(make_vec_env(env_id, n_envs=1)).n_actors == 2
