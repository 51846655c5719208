"""Presets are package data, and Python reads the same entries as rl-zoo3."""

import gymnasium as gym
import pytest
import yaml
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_ald import ALD, VMPO
from sb3_ald.preset import PRESETS, constructor_kwargs, load_preset, preset_file


def test_every_preset_is_package_data_and_the_experiments_links_point_at_them():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    files = sorted(PRESETS.glob("*.yml"))
    assert {p.name for p in files} >= {"ald.yml", "ald_cpu.yml", "vmpo.yml", "vmpo_cpu.yml"}
    for path in files:
        assert (root / "experiments" / path.name).resolve() == path.resolve()


def test_load_preset_takes_the_env_entry_else_the_default():
    entry = load_preset("ald", "cpu", "IMaze-9-v0")
    raw = yaml.safe_load(preset_file("ald", "cpu").read_text())
    assert entry == raw["IMaze-9-v0"]
    assert load_preset("ald", "cpu", "SomeoneElsesEnv-v0") == raw["default"]
    assert "n_timesteps" not in constructor_kwargs(entry)
    with pytest.raises(ValueError, match="preset must be one of"):
        preset_file("ald", "gpu")
    with pytest.raises(ValueError, match="no preset family 'sac'"):
        preset_file("sac", "cpu")


def test_a_lin_learning_rate_decays_to_zero_over_the_run_as_rl_zoo3_reads_it():
    kwargs = constructor_kwargs({"learning_rate": "lin_2e-3", "n_steps": 20, "n_timesteps": 1000})
    model = VMPO(
        "LstmPolicy",
        "IMaze-9-v0",
        n_envs=2,
        batch_size=2,
        vec_env_cls=DummyVecEnv,
        async_learner=False,
        **kwargs,
    )
    assert [model.lr_schedule(p) for p in (1.0, 0.5, 0.0)] == pytest.approx([2e-3, 1e-3, 0.0])
    model.learn(2 * 20 * 2)  # two rollouts: the second's update is made halfway through the run
    assert model.policy.optimizer.param_groups[0]["lr"] == pytest.approx(1e-3)
    model.close()
    for bad in ("exp_1e-3", "lin_fast", "0.001"):
        with pytest.raises(ValueError, match="learning_rate must be a number or 'lin_<start>'"):
            constructor_kwargs({"learning_rate": bad})


def test_from_preset_builds_what_the_entry_says():
    model = ALD.from_preset("cpu", "IMaze-9-v0", n_envs=2, seed=3)
    entry = load_preset("ald", "cpu", "IMaze-9-v0")
    assert isinstance(model.env, DummyVecEnv) and model.n_envs == 2 and model.seed == 3
    assert model.batch_size == entry["batch_size"] and model.target_dprl == entry["target_dprl"]
    assert model.learner_policy_kwargs == entry["learner_policy_kwargs"]
    model.close()
    gtrxl = VMPO.from_preset("cpu", "IMaze-9-v0", policy="GTrXLPolicy", n_envs=2)
    assert type(gtrxl.policy).__name__ == "GTrXLPolicy"
    assert gtrxl.policy_kwargs == load_preset("vmpo_gtrxl", "cpu", "IMaze-9-v0")["policy_kwargs"]
    gtrxl.close()
    with pytest.raises(ValueError, match="ALD's presets are for LstmPolicy policies"):
        ALD.from_preset("cpu", "IMaze-9-v0", policy="GTrXLPolicy")


def test_from_preset_on_an_env_without_an_entry_uses_the_default():
    assert gym.spec("CartPole-v1")
    model = VMPO.from_preset("cpu", "CartPole-v1", n_envs=2)
    assert model.n_epochs == load_preset("vmpo", "cpu", "CartPole-v1")["n_epochs"]
    model.close()


def test_from_preset_normalises_observations_as_rl_zoo3_does():
    import rl_zoo3.import_envs  # noqa: F401  (registers CartPoleNoVel-v1)
    from stable_baselines3.common.vec_env import VecNormalize

    model = VMPO.from_preset("cpu", "CartPoleNoVel-v1", n_envs=2)
    assert isinstance(model.env, VecNormalize) and model.env.norm_obs and not model.env.norm_reward
    assert model.env.gamma == 0.98 and model.env.num_envs == 2 and model.vtrace_lambda == 0.8
    model.close()


@pytest.mark.parametrize("family", ["ald", "vmpo"])
def test_the_public_benchmark_entries_are_the_same_in_the_paper_and_cpu_presets(family):
    # rl-zoo3 reads each -conf file on its own and YAML cannot include another file, so these entries
    # are written twice; a change to one copy must reach the other.
    from sb3_ald.bench.external import ENVS

    paper = yaml.safe_load(preset_file(family, "paper").read_text())
    cpu = yaml.safe_load(preset_file(family, "cpu").read_text())
    for env_id in ("default", *ENVS):
        assert paper[env_id] == cpu[env_id], f"{family}: the {env_id} entries differ"


@pytest.mark.parametrize(
    ("cls", "policy", "family"),
    [
        (ALD, "LstmPolicy", "ald_ppo"),
        (VMPO, "LstmPolicy", "vmpo_ppo"),
        (VMPO, "GTrXLPolicy", "vmpo_gtrxl_ppo"),
    ],
)
def test_from_preset_with_ppo_reads_the_families_ppo_entries(cls, policy, family):
    entry = load_preset(family, "cpu", "IMaze-9-v0")  # the default entry
    assert entry["learner_objective"] == "ppo"
    model = cls.from_preset("cpu", "IMaze-9-v0", policy=policy, learner_objective="ppo", n_envs=2)
    assert model.learner_objective == "ppo" and model.n_minibatches == entry["n_minibatches"]
    transformer = cls is ALD or policy == "GTrXLPolicy"
    assert type(model.learner_model).__name__ == ("GTrXLPolicy" if transformer else "LstmPolicy")
    model.close()
    with pytest.raises(ValueError, match="has CPU presets only"):
        cls.from_preset("paper", "IMaze-9-v0", policy=policy, learner_objective="ppo")
