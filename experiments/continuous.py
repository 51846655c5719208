"""Continuous actions with memory: VMPO-LSTM and ALD beside RecurrentPPO and a random policy.

    python experiments/continuous.py --env PendulumNoVel-v1 --steps 200000 --seeds 1

rl-zoo3's ``PendulumNoVel-v1`` is Pendulum without its angular velocity, so the policy must infer
it from consecutive angles. Each method trains for ``--steps`` env steps (one after the other, one
torch thread), and is then evaluated for 20 deterministic episodes. Writes to
``experiments/results/continuous/<env>/``: one CSV per run (env steps, wall seconds, mean return of
the last 20 training episodes), ``summary.json`` (final training return and deterministic eval,
mean and std over seeds, wall seconds, the machine, and the date and command of each method) and
``curves.png``. A rerun with some ``--methods`` into the same folder, at the same env and ``--steps``,
keeps the other methods' results.

Our methods use a Gaussian policy (state-independent log std) and V-MPO's decoupled trust region;
RecurrentPPO runs rl-zoo3's tuned ``ppo_lstm.yml`` entry for the env (VecNormalize included, read from
rl-zoo3's file as ``bench external`` reads it), which
explores with gSDE (noise that depends on the state and is resampled every 4 steps); ``recurrent-ppo-nosde``
is the same entry with SB3's state-independent Gaussian noise, as our policies explore, and
``recurrent-ppo-actor`` that one again with our actor's shape (one LSTM for policy and value, linear heads),
``recurrent-ppo-shared`` with one LSTM for both but the entry's hidden layer per head.
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import sys
import time
from datetime import date
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import rl_zoo3.import_envs  # noqa: F401  (registers the NoVel envs)

from envs.bench import machine
from sb3_ald import ALD, VMPO
from sb3_ald.bench.external import ppo_lstm_settings

RESULTS = Path(__file__).resolve().parent / "results" / "continuous"
N_ENVS = 8
# Small-budget settings: 4 gradient steps per batch, and wider trust regions than V-MPO's paper
OURS = dict(
    n_steps=20,
    batch_size=16,
    gamma=0.9,
    learning_rate=1e-3,
    n_epochs=4,
    eps_alpha_mean=0.05,
    eps_alpha_cov=5e-4,
    n_envs=N_ENVS,
    vec_env_cls=DummyVecEnv,
)
LEARNER = dict(d_model=64, n_layers=2, n_heads=4, head_dim=16, mem_len=32)
# RecurrentPPO's networks other than rl-zoo3's (a critic LSTM of its own, a hidden layer per head), to tell
# the model from the algorithm: our actor's shape (one LSTM shared by policy and value, linear heads), and one
# between
SHAPES = {
    "recurrent-ppo-actor": dict(shared_lstm=True, enable_critic_lstm=False, net_arch=dict(pi=[], vf=[])),
    "recurrent-ppo-shared": dict(shared_lstm=True, enable_critic_lstm=False, net_arch=dict(pi=[64], vf=[64])),
}


class Curve(BaseCallback):
    """(env steps, wall seconds, mean return of the last 20 episodes) after each rollout."""

    def __init__(self) -> None:
        super().__init__()
        self.rows: list[tuple[int, float, float]] = []
        self._began = time.perf_counter()

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        episodes = list(self.model.ep_info_buffer)[-20:]  # SB3 keeps the last episodes' Monitor infos
        if episodes:
            mean = float(np.mean([e["r"] for e in episodes]))
            self.rows.append((self.num_timesteps, time.perf_counter() - self._began, mean))


def build(method: str, env_id: str, seed: int) -> Any:
    if method == "vmpo-lstm":
        return VMPO("LstmPolicy", env_id, policy_kwargs={"lstm_hidden_size": 64}, seed=seed, **OURS)
    if method == "ald":
        return ALD(
            "LstmPolicy",
            env_id,
            policy_kwargs={"lstm_hidden_size": 64},
            learner_policy_kwargs=LEARNER,
            n_distill_workers=1,
            target_dprl=2.0,
            seed=seed,
            **OURS,
        )
    if method.startswith("recurrent-ppo"):
        from sb3_contrib import RecurrentPPO

        kwargs, normalize, n_envs = ppo_lstm_settings(env_id)  # rl-zoo3's entry, as bench external takes it
        env = make_vec_env(env_id, n_envs=n_envs, seed=seed)
        if normalize is not None:
            env = VecNormalize(env, **normalize)
        if method != "recurrent-ppo":  # i.i.d. Gaussian noise, as our policies explore
            kwargs.update(use_sde=False, sde_sample_freq=-1)
        kwargs["policy_kwargs"] = {**kwargs.get("policy_kwargs", {}), **SHAPES.get(method, {})}
        return RecurrentPPO("MlpLstmPolicy", env, seed=seed, device="cpu", **kwargs)
    raise ValueError(f"method must be one of {METHODS}, got {method!r}")


METHODS = (
    "random",
    "vmpo-lstm",
    "ald",
    "recurrent-ppo",
    "recurrent-ppo-nosde",
    "recurrent-ppo-actor",
    "recurrent-ppo-shared",
)


def random_returns(env_id: str, episodes: int, seed: int) -> list[float]:
    env = gym.make(env_id)
    env.action_space.seed(seed)
    returns = []
    for episode in range(episodes):
        env.reset(seed=seed + episode)
        total, done = 0.0, False
        while not done:
            _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            total, done = total + float(reward), terminated or truncated
        returns.append(total)
    return returns


def evaluate(model: Any, env_id: str, seed: int) -> list[float]:
    env = make_vec_env(env_id, n_envs=1, seed=10_000 + seed)
    if isinstance(model.get_env(), VecNormalize):  # the statistics the model trained with, frozen
        env = VecNormalize(env, training=False, norm_reward=False)
        env.obs_rms = model.get_env().obs_rms
    returns, _ = evaluate_policy(
        model, env, n_eval_episodes=20, deterministic=True, return_episode_rewards=True
    )
    return [float(r) for r in returns]


def run(method: str, env_id: str, steps: int, seed: int, out: Path) -> dict[str, Any]:
    th.manual_seed(seed)
    if method == "random":
        returns = random_returns(env_id, 20, seed)
        return {"final_train_return": float(np.mean(returns)), "eval": returns, "seconds": 0.0}
    model, curve = build(method, env_id, seed), Curve()
    began = time.perf_counter()
    model.learn(steps, callback=curve)
    seconds = time.perf_counter() - began
    with open(out / f"{method}_seed{seed}.csv", "w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(["env_steps", "seconds", "mean_return_last_20"])
        writer.writerows(curve.rows)
    result = {
        "final_train_return": curve.rows[-1][2] if curve.rows else float("nan"),
        "eval": evaluate(model, env_id, seed),
        "seconds": seconds,
    }
    if hasattr(model, "close"):
        model.close()
    return result


def plot(out: Path, methods: list[str], seeds: int, random_mean: float) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib is not installed (pip install -e '.[plots]'): no figure")
        return
    fig, ax = plt.subplots(figsize=(7, 4))
    for method in methods:
        for seed in range(seeds):
            path = out / f"{method}_seed{seed}.csv"
            if not path.exists():
                continue
            rows = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
            if rows.shape[1] != 3:  # no episode ended within the run
                continue
            ax.plot(rows[:, 0], rows[:, 2], label=method if seed == 0 else None, alpha=0.8)
    ax.axhline(random_mean, color="grey", linestyle="--", label="random policy")
    ax.set_xlabel("env steps")
    ax.set_ylabel("mean return, last 20 training episodes")
    ax.set_title(out.name)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=120)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--env", default="PendulumNoVel-v1")
    parser.add_argument("--steps", type=int, default=200_000)
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    out = args.out or RESULTS / args.env
    out.mkdir(parents=True, exist_ok=True)
    command = "python experiments/continuous.py " + " ".join(argv if argv is not None else sys.argv[1:])
    summary: dict[str, Any] = {
        "command": command,
        "env": args.env,
        "env_steps": args.steps,
        "machine": machine(),
        "date": date.today().isoformat(),
        "methods": earlier_methods(out, args.env, args.steps),
    }
    for method in args.methods:
        results = [run(method, args.env, args.steps, seed, out) for seed in range(args.seeds)]
        evals = [statistics.mean(r["eval"]) for r in results]
        summary["methods"][method] = {
            "final_train_return_mean": statistics.mean(r["final_train_return"] for r in results),
            "eval_return_mean": statistics.mean(evals),
            "eval_return_std_over_seeds": statistics.pstdev(evals),
            "seconds_median": statistics.median(r["seconds"] for r in results),
            "date": summary["date"],
            "command": command,
            "per_seed": results,
        }
        print(method, json.dumps({k: v for k, v in summary["methods"][method].items() if k != "per_seed"}))
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    random_mean = summary["methods"].get("random", {}).get("eval_return_mean", float("nan"))
    plot(out, [m for m in summary["methods"] if m != "random"], args.seeds, random_mean)


def earlier_methods(out: Path, env_id: str, steps: int) -> dict[str, Any]:
    """The methods an earlier run wrote into ``out`` for the same env and budget, each with the date and
    command it ran under: a rerun of some methods keeps the others rather than retrain them."""
    path = out / "summary.json"
    if not path.exists():
        return {}
    earlier = json.loads(path.read_text())
    if earlier.get("env") != env_id or earlier.get("env_steps") != steps:
        return {}
    stamp = {"date": earlier["date"], "command": earlier["command"]}
    return {method: {**stamp, **entry} for method, entry in earlier["methods"].items()}


if __name__ == "__main__":
    main()
