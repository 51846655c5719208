"""Every entry of every experiment file builds the model it describes, with the settings it claims."""

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import yaml
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv

import envs
from sb3_ald.ald import ALD
from sb3_ald.bench.external import ENVS
from sb3_ald.policies import AsymmetricPolicy, GTrXLPolicy, LstmPolicy
from sb3_ald.vmpo import VMPO

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"
FILES = {
    "ald": (ALD, LstmPolicy),
    "vmpo": (VMPO, LstmPolicy),
    "vmpo_gtrxl": (VMPO, GTrXLPolicy),
    "asymmetric": (VMPO, AsymmetricPolicy),
}
NOT_ALGORITHM_ARGS = ("n_envs", "n_timesteps", "normalize")
SMALL_BUDGET = ("vmpo", "vmpo_cpu", "ald", "ald_cpu")  # files with the small-budget entries below
PUBLIC = (*ENVS, "popgym-VelocityOnlyCartpoleEasy-v0")  # public memory benchmarks, and popgym's own spelling
POPGYM = (
    "popgym-RepeatPreviousEasy-v0",
    "popgym-NoisyPositionOnlyCartPoleEasy-v0",
    "popgym-VelocityOnlyCartPoleEasy-v0",
)


def entries():
    for name in FILES:
        for preset in ("", "_cpu"):
            config = yaml.safe_load((EXPERIMENTS / f"{name}{preset}.yml").read_text())
            config.pop("default", None)  # the fallback for other envs (below)
            for env_id in PUBLIC:  # public memory benchmarks (below)
                config.pop(env_id, None)
            assert set(config) == set(envs.ENV_IDS), f"{name}{preset}.yml must cover every env"
            for env_id, hyperparams in config.items():
                yield pytest.param(name, preset, env_id, hyperparams, id=f"{name}{preset}-{env_id}")


@pytest.mark.parametrize("name, preset, env_id, hyperparams", list(entries()))
def test_entry_builds_its_model(name, preset, env_id, hyperparams):
    algo_class, policy_class = FILES[name]
    kwargs = {k: v for k, v in hyperparams.items() if k not in NOT_ALGORITHM_ARGS}
    model = algo_class(env=make_vec_env(env_id, n_envs=1, vec_env_cls=DummyVecEnv), **kwargs)
    assert type(model.policy) is policy_class
    paper = preset == ""
    assert hyperparams["n_envs"] == (30 if paper else 32)
    assert model.actors == ("processes" if paper else "vecenv")  # the paper's actors: batch-1 processes
    assert model.batch_size == (64 if paper else 32) and model.n_steps == 20
    assert model.learning_rate == (1e-4 if paper else 1e-3) and model.gamma == 0.99
    lstm = getattr(model.policy, "lstm_hidden_size", None)
    assert lstm in (None, 32 if env_id.startswith("IMaze") else 128)
    transformer = model.learner.gtrxl if name == "ald" else getattr(model.policy, "gtrxl", None)
    transformer = transformer or getattr(model.policy, "critic", None)
    if transformer is not None:
        expected_layers = (2 if env_id == "IMaze-9-v0" else 4) if paper else 2
        assert transformer.d_model == (256 if paper else 64) and transformer.n_layers == expected_layers
        assert transformer.n_heads == (8 if paper else 4) and transformer.mem_len == (64 if paper else 32)
    if name == "ald":
        assert model.n_distill_workers == (8 if paper else 1)
        assert model.distill_policy_coef == 1.0 and model.distill_value_coef in (0.0, 0.1, 1.0)


@pytest.mark.parametrize("name", ["ald", "ald_cpu", "vmpo", "vmpo_cpu"])
def test_the_default_entry_builds_a_small_budget_model_for_any_env(name):
    hyperparams = yaml.safe_load((EXPERIMENTS / f"{name}.yml").read_text())["default"]
    kwargs = {k: v for k, v in hyperparams.items() if k not in NOT_ALGORITHM_ARGS}
    algo_class = ALD if name.startswith("ald") else VMPO
    model = algo_class(env=make_vec_env("CartPole-v1", n_envs=1, vec_env_cls=DummyVecEnv), **kwargs)
    assert model.actors == "vecenv" and model.n_epochs == 10 and model.batch_size == 8
    assert model.dual_learning_rate == 1e-2 and model.vtrace_lambda == 0.8
    if algo_class is ALD:  # the same distillation as a thread's, in 0.85-0.90x the time (issue 34)
        assert model.distill_in == "process"


@pytest.mark.parametrize("name", SMALL_BUDGET)
def test_the_cartpole_novel_entry_normalises_observations_at_rl_zoo3s_budget(name):
    import rl_zoo3.import_envs  # noqa: F401 (registers CartPoleNoVel-v1)

    hyperparams = yaml.safe_load((EXPERIMENTS / f"{name}.yml").read_text())["CartPoleNoVel-v1"]
    assert hyperparams["n_timesteps"] == 1e5 and hyperparams["n_envs"] == 8
    assert eval(hyperparams["normalize"]) == {"norm_obs": True, "norm_reward": False}  # as rl-zoo3 reads it
    kwargs = {k: v for k, v in hyperparams.items() if k not in NOT_ALGORITHM_ARGS}
    algo_class = ALD if name.startswith("ald") else VMPO
    model = algo_class(env=make_vec_env("CartPoleNoVel-v1", n_envs=1, vec_env_cls=DummyVecEnv), **kwargs)
    assert model.gamma == 0.98 and model.batch_size == 8
    assert model.n_epochs == (5 if name.startswith("ald") else 10)  # ALD's: half the updates (issue 34)


@pytest.mark.parametrize("env_id", POPGYM)
@pytest.mark.parametrize("name", SMALL_BUDGET)
def test_the_popgym_entries_are_the_default_entrys_settings_and_build_on_popgym(name, env_id):
    """The settings the side-by-side benchmark measured there (RepeatPrevious fell back to ``default:``);
    ALD's on the two cart-pole tasks: 5 gradient steps per batch and a one-layer learner, on RepeatPrevious
    6 steps, a memory of 8 and a distill process (issue 34); on the noisy-position task an input
    convolution of 16 steps and the actor distilled twice as fast and often, in a process (issue 33); the
    velocity-only task keeps the distill thread that the default had when it was measured."""
    pytest.importorskip("popgym")

    config = yaml.safe_load((EXPERIMENTS / f"{name}.yml").read_text())
    expected = dict(config["default"])
    if name.startswith("ald") and "CartPole" in env_id:
        expected["n_epochs"] = 5
        expected["learner_policy_kwargs"] = {**expected["learner_policy_kwargs"], "n_layers": 1}
    if name.startswith("ald") and "VelocityOnly" in env_id:
        del expected["distill_in"]  # measured with a distill thread, before the default took a process
    if name.startswith("ald") and "RepeatPrevious" in env_id:
        expected.update(n_epochs=6, distill_in="process")
        expected["learner_policy_kwargs"] = {**expected["learner_policy_kwargs"], "mem_len": 8}
    if name.startswith("ald") and "NoisyPosition" in env_id:
        expected.update(distill_learning_rate=2e-3, target_dprl=20.0, distill_in="process")
        expected["learner_policy_kwargs"] = {**expected["learner_policy_kwargs"], "input_conv": 16}
    assert config[env_id] == expected
    algo_class = ALD if name.startswith("ald") else VMPO
    preset = "cpu" if name.endswith("_cpu") else "paper"
    model = algo_class.from_preset(preset, env_id, n_envs=1, seed=0, n_steps=4, batch_size=1)
    model.learn(8)
    model.close()


def test_popgyms_velocity_only_cartpole_is_the_same_env_in_either_spelling():
    pytest.importorskip("popgym")
    from sb3_ald.registry import register_envs

    config = yaml.safe_load((EXPERIMENTS / "ald_cpu.yml").read_text())
    assert config["popgym-VelocityOnlyCartpoleEasy-v0"] == config["popgym-VelocityOnlyCartPoleEasy-v0"]
    for env_id in ("popgym-VelocityOnlyCartPoleEasy-v0", "popgym-VelocityOnlyCartpoleEasy-v0"):
        register_envs(env_id)
    ours, theirs = (gym.make(f"popgym-VelocityOnly{name}Easy-v0") for name in ("CartPole", "Cartpole"))
    assert type(ours.unwrapped) is type(theirs.unwrapped)
    first, second = ours.reset(seed=3)[0], theirs.reset(seed=3)[0]
    np.testing.assert_array_equal(first, second)
    ours.close()
    theirs.close()


def test_each_file_says_which_preset_it_is():
    for path in EXPERIMENTS.glob("*.yml"):
        header = path.read_text().split("\n\n")[0]
        assert ("PAPER preset" in header) != ("CPU preset" in header), path.name


@pytest.mark.parametrize("name", SMALL_BUDGET)
def test_the_public_benchmarks_entries_build_what_the_envs_need(name):
    """PendulumNoVel-v1 normalises its observations; MiniGrid-MemoryS7-v0 acts on the image alone."""
    pytest.importorskip("minigrid")
    import rl_zoo3.import_envs  # noqa: F401 (registers PendulumNoVel-v1)

    algo_class = ALD if name.startswith("ald") else VMPO
    preset = "cpu" if name.endswith("_cpu") else "paper"
    pendulum = algo_class.from_preset(preset, "PendulumNoVel-v1", n_envs=1, seed=0)
    assert type(pendulum.get_env()).__name__ == "VecNormalize" and pendulum.gamma == 0.9
    assert pendulum.action_space.shape == (1,)
    grid = algo_class.from_preset(preset, "MiniGrid-MemoryS7-v0", n_envs=1, seed=0, n_steps=4, batch_size=1)
    assert grid.observation_space.shape == (3, 7, 7)  # ImgObsWrapper's image, channel-first for the CNN
    grid.learn(8)
    grid.close()
    pendulum.close()


def test_the_ranking_probe_trains_both_algorithms_on_its_bandit():
    pytest.importorskip("sb3_contrib")
    from helpers import load_experiment

    probe = load_experiment("vmpo_ranking_probe")
    env = probe.OffsetBandit(k=3.0, f=4.0)
    obs, _ = env.reset(seed=0)
    _, reward, terminated, _, _ = env.step(obs)  # the best action: only the offset is left
    assert terminated and reward == pytest.approx(3.0 * np.sign(np.sin(4.0 * np.pi * obs[0])))
    for algo in ("vmpo", "ppo"):
        record = probe.run(algo, k=3.0, f=4.0, seed=0, steps=320)
        assert record["algo"] == algo and -4.0 < record["score"] <= 0.0


def test_a_probe_builds_its_entry_with_the_overrides_the_envs_and_their_normalisation_included():
    from helpers import load_experiment

    probe = load_experiment("probe")
    model, kwargs = probe.build("ald", "CartPoleNoVel-v1", 0, {"n_envs": 2, "batch_size": 2, "gamma": 0.9})
    assert model.n_envs == 2 and model.batch_size == 2 and model.gamma == 0.9
    assert "n_envs" not in kwargs
    model.close()
    overrides = {"n_envs": 1, "batch_size": 1, "normalize": True}
    model, kwargs = probe.build("ald", "PendulumNoVel-v1", 0, overrides)
    env = model.get_env()
    assert env.norm_obs and env.norm_reward and env.gamma == model.gamma == 0.9
    assert "normalize" not in kwargs
    model.close()


@pytest.mark.parametrize("sliding_window", [False, True])
def test_act_vs_sequence_measures_the_context_a_rollout_adds_past_the_memory(sliding_window):
    from helpers import load_experiment

    from sb3_ald.policies import GTrXLPolicy

    probe = load_experiment("act_vs_sequence")
    env = gym.make("IMaze-9-v0")
    th.manual_seed(0)
    kwargs = dict(d_model=32, n_layers=1, n_heads=2, head_dim=8, mem_len=3, sliding_window=sliding_window)
    policy = GTrXLPolicy(env.observation_space, env.action_space, lambda _: 1e-3, **kwargs)
    obs = th.rand(16, 2, *env.observation_space.shape, generator=th.Generator().manual_seed(0))
    starts = th.zeros(16, 2)
    starts[0] = 1.0
    actions = th.randint(0, env.action_space.n, (16, 2))
    gap = probe.gap(policy, obs, starts, actions, segment=8)
    assert gap["logit_gap_max_where_keys_fit"] < 1e-5
    assert (gap["logit_gap_max"] < 1e-5) == sliding_window
