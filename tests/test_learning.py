"""VMPO and ALD learn tasks that need memory: a quick recall task by default, I-Maze-9 in the slow suite."""

from pathlib import Path

import pytest
from helpers import RecallEnv, StopAtSuccess, small_budget_recall_model
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv

import sb3_ald  # noqa: F401
from sb3_ald.ald import ALD
from sb3_ald.vmpo import VMPO

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"


@pytest.mark.parametrize("async_learner", [pytest.param(False, marks=pytest.mark.slow), True])
def test_lstm_learns_to_recall_a_cue(async_learner):
    """A memoryless policy scores 0.5 here; 0.9 needs the LSTM to carry the cue over 6 steps."""
    env = make_vec_env(RecallEnv, n_envs=16, seed=0, vec_env_cls=DummyVecEnv, env_kwargs={"delay": 5})
    model = VMPO("LstmPolicy", env, learning_rate=3e-3, batch_size=16, seed=0, async_learner=async_learner)
    stop = StopAtSuccess(0.9)
    model.learn(400_000, callback=stop)
    assert stop.success >= 0.9, f"success {stop.success:.2f} after {model.num_timesteps} steps"


@pytest.mark.parametrize(
    "cls, preset, budget",
    [(VMPO, "vmpo_cpu.yml", 30_000), pytest.param(ALD, "ald_cpu.yml", 18_000, marks=pytest.mark.slow)],
    ids=["vmpo", "ald"],
)
def test_the_small_budget_settings_recall_a_cue_in_far_fewer_env_steps(cls, preset, budget):
    """The `default:` entry (one rollout per batch, 10 gradient steps on it, TD(lambda) targets, the duals
    at their own rate) reaches 0.9 here in 9-12k env steps with VMPO (seeds 0, 1; with one gradient step
    per batch, as in the paper, 76-132k) and in 10.6-12.6k with ALD (an LSTM 64 actor distilled from a
    small GTrXL at DpRL 10; one gradient step per batch: 19.5-21.5k, experiments/recall_budget.py)."""
    model = small_budget_recall_model(cls, EXPERIMENTS / preset)
    stop = StopAtSuccess(0.9)
    try:
        model.learn(budget, callback=stop)
    finally:
        model.close()
    assert stop.success >= 0.9, f"success {stop.success:.2f} after {model.num_timesteps} steps"


SLOW_PRESET = {"n_steps": 20, "batch_size": 32, "learning_rate": 1e-3, "target_update_interval": 10}


@pytest.mark.slow
@pytest.mark.parametrize(
    "policy, policy_kwargs, budget",
    [
        ("LstmPolicy", {}, 3_000_000),
        (
            "GTrXLPolicy",
            {"d_model": 64, "n_layers": 2, "n_heads": 4, "head_dim": 16, "mem_len": 32},
            1_000_000,
        ),
    ],
)
def test_vmpo_solves_imaze9(policy, policy_kwargs, budget):
    env = make_vec_env("IMaze-9-v0", n_envs=32, seed=0, vec_env_cls=DummyVecEnv)
    model = VMPO(policy, env, seed=0, policy_kwargs=policy_kwargs, **SLOW_PRESET)
    stop = StopAtSuccess(0.9)
    model.learn(budget, callback=stop)
    assert stop.success >= 0.9, f"success {stop.success:.2f} after {model.num_timesteps} steps"


ALD_SLOW_PRESET = {
    "learner_policy_kwargs": {"d_model": 64, "n_layers": 2, "n_heads": 4, "head_dim": 16, "mem_len": 32},
    "n_distill_workers": 1,
    "target_dprl": 2.0,
    **SLOW_PRESET,
}


@pytest.mark.slow
@pytest.mark.parametrize("actors", ["vecenv", "processes"])
def test_ald_solves_imaze9_with_fewer_env_steps_than_the_lstm_needs(actors):
    """The LSTM baseline needs ~1.2M env steps here (experiments/results/IMaze-9-v0); ALD ~0.55M, and
    ~0.49M on 8 actor processes at batch 1 (experiments/results/IMaze-9-v0-processes)."""
    env = "IMaze-9-v0"  # each of the 8 actor processes makes one
    if actors == "vecenv":
        env = make_vec_env(env, n_envs=32, seed=0, vec_env_cls=DummyVecEnv)
    model = ALD("LstmPolicy", env, n_envs=8, actors=actors, seed=0, **ALD_SLOW_PRESET)
    stop = StopAtSuccess(0.9)
    model.learn(1_000_000, callback=stop)
    assert stop.success >= 0.9, f"success {stop.success:.2f} after {model.num_timesteps} steps"
