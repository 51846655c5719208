"""Optuna samplers for ``python -m sb3_ald.train --algo ald|vmpo|appo|ald_ppo -optimize``, in rl-zoo3's table.

Each sampler suggests raw values (what the study records) and a converter turns them into constructor
arguments, so rl-zoo3's report of the best trial reads like a preset entry. The ranges bracket the
CPU presets: the small-budget settings (batches of one rollout, 10 epochs, lambda 0.8, duals at 1e-2)
and the paper's (batch 64, one epoch, lambda 1, no entropy bonus). ``appo`` (the baselines with PPO) and
``ald_ppo`` (ALD with PPO) sample PPO's own settings in place of V-MPO's: passes, minibatches, the clip.
"""

from __future__ import annotations

from typing import Any

import optuna


def _suggest_vmpo(trial: optuna.Trial, n_actions: int) -> dict[str, Any]:
    """``n_actions`` is rl-zoo3's: the action size for Box actions, else 0. A Gaussian policy's trust
    region has a bound for its mean and one for its covariance in place of ``eps_alpha``."""
    if n_actions > 0:
        trust_region = {
            "eps_alpha_mean": trial.suggest_float("eps_alpha_mean", 1e-3, 1e-1, log=True),
            "eps_alpha_cov": trial.suggest_float("eps_alpha_cov", 1e-5, 1e-3, log=True),
        }
    else:
        trust_region = {"eps_alpha": trial.suggest_float("eps_alpha", 1e-3, 3e-2, log=True)}
    return trust_region | {
        "learning_rate": trial.suggest_float("learning_rate", 1e-4, 3e-3, log=True),
        "dual_learning_rate": trial.suggest_float("dual_learning_rate", 1e-4, 3e-2, log=True),
        "n_steps": trial.suggest_categorical("n_steps", [10, 20, 40]),
        "batch_size": trial.suggest_categorical("batch_size", [8, 16, 32, 64]),
        "n_epochs": trial.suggest_categorical("n_epochs", [1, 4, 10, 20]),
        "vtrace_lambda": trial.suggest_categorical("vtrace_lambda", [0.8, 0.9, 0.95, 1.0]),
        "eps_eta": trial.suggest_float("eps_eta", 0.01, 1.0, log=True),
        # 0 is the paper's V-MPO; an entropy bonus keeps a small-budget policy exploring
        "ent_coef": trial.suggest_categorical("ent_coef", [0.0, 1e-3, 1e-2]),
        "lstm_hidden_size": trial.suggest_categorical("lstm_hidden_size", [32, 64, 128]),
        # a hidden layer of this width before each head (net_arch), 0 for none (the paper's actor)
        "head_layer": trial.suggest_categorical("head_layer", [0, 64]),
    }


def _suggest_ppo(trial: optuna.Trial) -> dict[str, Any]:
    """PPO's ranges, around rl-zoo3's ppo_lstm entries (clip 0.1-0.3, up to 10 passes), over trajectories."""
    return {
        "learner_objective": "ppo",
        "learning_rate": trial.suggest_float("learning_rate", 1e-4, 3e-3, log=True),
        "n_steps": trial.suggest_categorical("n_steps", [20, 40, 128]),
        "batch_size": trial.suggest_categorical("batch_size", [8, 16, 32]),
        "n_epochs": trial.suggest_categorical("n_epochs", [1, 4, 10]),
        "n_minibatches": trial.suggest_categorical("n_minibatches", [1, 2, 4, 8]),
        "clip_range": trial.suggest_categorical("clip_range", [0.1, 0.2, 0.3]),
        "vtrace_lambda": trial.suggest_categorical("vtrace_lambda", [0.8, 0.9, 0.95, 1.0]),
        "ent_coef": trial.suggest_categorical("ent_coef", [0.0, 1e-3, 1e-2]),
        "max_grad_norm": trial.suggest_categorical("max_grad_norm", [0.5, 1.0]),
        "lstm_hidden_size": trial.suggest_categorical("lstm_hidden_size", [32, 64, 128]),
        "head_layer": trial.suggest_categorical("head_layer", [0, 64]),
    }


def convert_vmpo_params(params: dict[str, Any]) -> dict[str, Any]:
    """Raw suggestions -> VMPO's arguments (the LSTM width and any head layer go into ``policy_kwargs``).

    Studies from before ``head_layer`` was sampled lack it: none.
    """
    kwargs = dict(params)
    kwargs["policy_kwargs"] = {"lstm_hidden_size": kwargs.pop("lstm_hidden_size")}
    head_layer = kwargs.pop("head_layer", 0)
    if head_layer:
        kwargs["policy_kwargs"]["net_arch"] = [head_layer]
    return kwargs


def sample_vmpo_params(
    trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict
) -> dict[str, Any]:
    return convert_vmpo_params(_suggest_vmpo(trial, n_actions))


def convert_ald_params(params: dict[str, Any]) -> dict[str, Any]:
    """Raw suggestions -> ALD's arguments (the learner's size goes into ``learner_policy_kwargs``)."""
    kwargs = convert_vmpo_params(params)
    d_model = kwargs.pop("d_model")
    kwargs["learner_policy_kwargs"] = {
        "d_model": d_model,
        "n_layers": kwargs.pop("n_layers"),
        "n_heads": 4,
        "head_dim": d_model // 4,
        "mem_len": 32,
    }
    if "input_conv" in kwargs:  # studies from before it was suggested have none
        kwargs["learner_policy_kwargs"]["input_conv"] = kwargs.pop("input_conv")
    return kwargs


def sample_ald_params(
    trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict
) -> dict[str, Any]:
    raw = _suggest_vmpo(trial, n_actions)
    raw.update(
        target_dprl=trial.suggest_categorical("target_dprl", [1.0, 2.0, 5.0, 10.0]),
        distill_value_coef=trial.suggest_categorical("distill_value_coef", [0.0, 0.1, 1.0]),
        d_model=trial.suggest_categorical("d_model", [32, 64, 128]),
        n_layers=trial.suggest_categorical("n_layers", [1, 2, 4]),
        input_conv=trial.suggest_categorical("input_conv", [1, 4]),
    )
    return convert_ald_params(raw)


def sample_appo_params(
    trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict
) -> dict[str, Any]:
    return convert_vmpo_params(_suggest_ppo(trial))


def sample_ald_ppo_params(
    trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict
) -> dict[str, Any]:
    raw = _suggest_ppo(trial)
    raw.update(
        target_dprl=trial.suggest_categorical("target_dprl", [2.0, 5.0, 10.0, 20.0]),
        actor_update_interval=trial.suggest_categorical("actor_update_interval", [1, 5, 10]),
        d_model=trial.suggest_categorical("d_model", [32, 64, 128]),
        n_layers=trial.suggest_categorical("n_layers", [1, 2]),
        input_conv=trial.suggest_categorical("input_conv", [1, 4]),
    )
    return convert_ald_params(raw)
