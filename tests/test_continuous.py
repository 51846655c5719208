"""experiments/continuous.py: reruns keep the other methods' results; RecurrentPPO runs rl-zoo3's entry."""

import json

from helpers import load_experiment


def test_a_rerun_of_one_method_keeps_the_others_at_the_same_budget(tmp_path):
    continuous = load_experiment("continuous")
    common = ["--env", "Pendulum-v1", "--out", str(tmp_path)]
    continuous.main([*common, "--steps", "160", "--methods", "vmpo-lstm"])
    first = json.loads((tmp_path / "summary.json").read_text())["methods"]["vmpo-lstm"]
    assert (tmp_path / "vmpo-lstm_seed0.csv").exists()

    continuous.main([*common, "--steps", "160", "--methods", "random"])
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert set(summary["methods"]) == {"vmpo-lstm", "random"}
    assert summary["methods"]["vmpo-lstm"] == first  # kept, with the command it ran under
    assert "--methods vmpo-lstm" in first["command"] and "--methods random" in summary["command"]

    continuous.main([*common, "--steps", "320", "--methods", "random"])  # another budget: nothing kept
    assert set(json.loads((tmp_path / "summary.json").read_text())["methods"]) == {"random"}


def test_recurrent_ppo_takes_rl_zoo3s_entry_and_changes_only_what_its_variant_names():
    continuous = load_experiment("continuous")
    zoo = continuous.build("recurrent-ppo", "PendulumNoVel-v1", seed=0)
    # rl-zoo3's ppo_lstm.yml entry for PendulumNoVel-v1
    assert (zoo.n_envs, zoo.n_steps, zoo.gamma, zoo.gae_lambda, zoo.n_epochs) == (4, 1024, 0.9, 0.95, 10)
    assert zoo.use_sde and zoo.sde_sample_freq == 4
    assert (
        zoo.policy_kwargs["net_arch"] == {"pi": [64], "vf": [64]} and zoo.policy_kwargs["enable_critic_lstm"]
    )
    assert zoo.get_env().norm_reward and zoo.get_env().gamma == 0.9  # normalize: True, with the entry's gamma

    nosde = continuous.build("recurrent-ppo-nosde", "PendulumNoVel-v1", seed=0)
    assert not nosde.use_sde and nosde.policy_kwargs == zoo.policy_kwargs and nosde.n_steps == zoo.n_steps

    actor = continuous.build("recurrent-ppo-actor", "PendulumNoVel-v1", seed=0)
    assert not actor.use_sde and actor.policy_kwargs["shared_lstm"]
    assert actor.policy_kwargs["net_arch"] == {"pi": [], "vf": []}
    assert actor.policy_kwargs["lstm_hidden_size"] == 64  # the rest of the entry's policy_kwargs kept
