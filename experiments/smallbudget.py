"""Small-budget check of VMPO / ALD on one env: train, evaluate, print what the learner logged.

    PYTHONPATH=. python experiments/smallbudget.py --algo vmpo --env CartPoleNoVel-v1 --steps 100000 \
        --seed 0 --kwargs '{"n_epochs": 10}'

Runs the learner inline (``async_learner=False``) over a DummyVecEnv (behind the preset entry's
``env_wrapper``, else the one the benchmarks give the env), so one seed gives one result.
Prints one JSON line: mean training return of the last 100 episodes, deterministic (and stochastic)
evaluation over 20 episodes, seconds, and the learner's diagnostics (eta, alpha, KL, value loss,
advantage std, effective sample size of the top-half weights) averaged over the first, middle and
last tenth of the updates, so one can see whether the temperature or the trust region moves.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import gymnasium as gym
import numpy as np
import yaml
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecNormalize

from sb3_ald import ALD, VMPO
from sb3_ald.bench.external import WRAPPERS, make_envs, ppo_lstm_settings, with_training_statistics
from sb3_ald.paper_envs import machine
from sb3_ald.preset import linear_schedules
from sb3_ald.registry import register_envs

try:
    from sb3_contrib import RecurrentPPO
except ImportError:  # only the reference run needs it
    RecurrentPPO = None

DIAGNOSTICS = (
    "eta",
    "alpha",
    "kl",
    "alpha_mean",  # a Gaussian's trust region has a mean and a covariance part
    "kl_mean",
    "alpha_cov",
    "kl_cov",
    "std",  # a Gaussian's, averaged over its action dims
    "value_loss",
    "advantage_std",
    "top_ess",
    "popart_std",
    "learner_actor_kl",
    "distill_policy_kl",
    "distill_value_loss",
)


def _preset(algo: str, env_id: str, preset: str | None) -> dict[str, Any]:
    """The ``env_id`` entry of a yaml preset (else its ``default:``), as constructor arguments."""
    if preset is None:
        return {}
    with open(preset) as file:
        entries = yaml.safe_load(file)
    entry = dict(entries.get(env_id, entries["default"]))
    for key in ("n_timesteps", "policy", "normalize"):
        entry.pop(key, None)
    return entry


def zoo_ppo_lstm(env_id: str) -> tuple[dict[str, Any], bool]:
    """rl-zoo3's tuned RecurrentPPO entry for ``env_id`` as constructor arguments, and whether it
    normalises observations."""
    kwargs, normalize, _ = ppo_lstm_settings(env_id)
    return kwargs, normalize is not None


def run(
    algo: str, env_id: str, steps: int, seed: int, kwargs: dict[str, Any], normalize: bool, n_eval: int = 20
) -> dict:
    """Train one model and evaluate it; ``normalize`` wraps the envs in VecNormalize (observations
    only, as rl-zoo3's ``normalize: true`` entries do for on-policy algorithms' obs)."""
    if env_id not in gym.registry:
        register_envs(env_id)
    n_envs = kwargs.pop("n_envs", 8)
    wrapper = kwargs.pop("env_wrapper", WRAPPERS.get(env_id))  # a preset's, else what the benchmark needs
    if algo == "ppo_lstm":
        kwargs, normalize = zoo_ppo_lstm(env_id)
    env = make_envs(env_id, wrapper, n_envs, seed)
    if normalize:  # rl-zoo3's `normalize: true` scales RecurrentPPO's rewards too
        reward = algo == "ppo_lstm"
        env = VecNormalize(env, norm_obs=True, norm_reward=reward, gamma=kwargs.get("gamma", 0.99))
    if algo == "ppo_lstm":
        model = RecurrentPPO("MlpLstmPolicy", env, seed=seed, **kwargs)
        began = time.perf_counter()
        model.learn(steps)
        return _evaluate(model, env, env_id, wrapper, seed, n_eval, time.perf_counter() - began) | {
            "algo": algo,
            "steps": steps,
            "kwargs": "rl-zoo3 ppo_lstm.yml",
            "normalize": normalize,
        }
    cls = ALD if algo == "ald" else VMPO
    shown = dict(kwargs)
    kwargs = linear_schedules(kwargs)  # rl-zoo3's "lin_<start>": linear decay to 0
    policy = kwargs.pop("policy", "LstmPolicy")  # VMPO with "GTrXLPolicy": the ALD learner on its own
    model = cls(policy, env, seed=seed, async_learner=False, **kwargs)
    history: list[dict[str, float]] = []  # every update's stats, not only the logged means
    model.objective.stats.listeners.append(lambda stats: history.append(dict(stats)))
    if algo == "ald":
        distill_history: list[dict[str, float]] = []
        model.distillation.distiller.stats.listeners.append(lambda stats: distill_history.append(dict(stats)))
    began = time.perf_counter()
    model.learn(steps)
    seconds = time.perf_counter() - began
    result: dict[str, Any] = {"algo": algo, "steps": steps, "kwargs": shown, "normalize": normalize}
    result |= _evaluate(model, env, env_id, wrapper, seed, n_eval, seconds)
    result["updates"] = len(history)
    result["diagnostics"] = _phases(history)
    if algo == "ald":  # the learner never acts in training; how good is what the actor is distilled from?
        learner, _ = evaluate_policy(
            model.learner, _eval_env(env, env_id, wrapper, seed), n_eval, deterministic=True
        )
        result["eval_learner_deterministic"] = round(float(learner), 1)
        result["diagnostics"].update(_phases(distill_history))
        result["distill_steps"] = len(distill_history)
    model.close()
    return result


def _evaluate(
    model: Any, env: Any, env_id: str, wrapper: str | None, seed: int, n_eval: int, seconds: float
) -> dict[str, Any]:
    """Training return of the last 100 episodes, and deterministic and stochastic evaluation."""
    buffer = model.ep_info_buffer
    train_return = float(np.mean([info["r"] for info in buffer])) if buffer else 0.0
    eval_env = _eval_env(env, env_id, wrapper, seed)
    det, det_std = evaluate_policy(model, eval_env, n_eval_episodes=n_eval, deterministic=True)
    sto, _ = evaluate_policy(model, eval_env, n_eval_episodes=n_eval, deterministic=False)
    eval_env.close()
    return {
        "env": env_id,
        "seed": seed,
        "train_return_last100": round(train_return, 1),
        "eval_deterministic": round(float(det), 1),
        "eval_deterministic_std": round(float(det_std), 1),
        "eval_stochastic": round(float(sto), 1),
        "seconds": round(seconds, 1),
    }


def _eval_env(env: Any, env_id: str, wrapper: str | None, seed: int) -> Any:
    """One env, seeded apart from training; with the training envs' observation statistics, frozen."""
    return with_training_statistics(make_envs(env_id, wrapper, 1, seed + 1000), env)


def _phases(history: list[dict[str, float]]) -> dict[str, list[float]]:
    """Each diagnostic averaged over the first, middle and last tenth of the updates."""
    n = len(history)
    if n == 0:
        return {}
    tenth = max(1, n // 10)
    windows = [history[:tenth], history[n // 2 - tenth // 2 : n // 2 - tenth // 2 + tenth], history[-tenth:]]
    out: dict[str, list[float]] = {}
    for name in DIAGNOSTICS:
        key = f"train/{name}"
        if any(key in row for row in history):
            out[name] = [
                float(f"{np.mean([row[key] for row in window if key in row]):.4g}") for window in windows
            ]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--algo", choices=("vmpo", "ald", "ppo_lstm"), default="vmpo")
    parser.add_argument("--env", default="CartPoleNoVel-v1")
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--seed", type=int, nargs="+", default=[0])
    parser.add_argument("--preset", default=None, help="a yaml preset whose entry for --env gives the kwargs")
    parser.add_argument("--kwargs", default="{}", help="JSON constructor arguments, over the preset's")
    parser.add_argument("--normalize", action="store_true", help="VecNormalize the observations")
    args = parser.parse_args()
    gym.logger.min_level = 40
    for seed in args.seed:
        kwargs = {**_preset(args.algo, args.env, args.preset), **json.loads(args.kwargs)}
        result = run(args.algo, args.env, args.steps, seed, kwargs, args.normalize)
        print(json.dumps(result | {"machine": machine()}), flush=True)  # seconds compare within one machine


if __name__ == "__main__":
    main()
