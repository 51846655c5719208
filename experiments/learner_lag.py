"""Does ALD's actor lag its learner, or does its learner lag the GTrXL baseline? (issue 14)

    python experiments/learner_lag.py --seeds 3

Trains ALD with the CPU preset on I-Maze 9 (figure 4's ALD run) and, every ``--every`` env steps, plays
``--episodes`` episodes with a snapshot of its learner (the GTrXL) and of its actor (the LSTM), sampling
actions as in training, on envs of their own. ALD's success curve is its actor's; if the learner reaches
0.9 where the GTrXL baseline does and the actor only later, distillation is the lag; if the learner is
late too, the learner's learning from the actor's data is. Writes one CSV per seed and ``learner_lag.json``
(env steps at which each first reaches ``--threshold``, with the baseline's from figure 4's runs on disk)
under ``experiments/results/IMaze-9-v0/learner_lag/``.
"""

from __future__ import annotations

import argparse
import copy
import csv
import json
import statistics
from datetime import date
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from reproduce import build, hyperparams
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

import sb3_ald  # noqa: F401 (registers the envs)
from envs.bench import machine

ENV = "IMaze-9-v0"
RESULTS = Path(__file__).resolve().parent / "results" / ENV


def success_rate(policy: Any, env: VecEnv) -> float:
    """One episode in each of ``env``'s envs, actions sampled from ``policy``: the share that succeeded."""
    successes: list[float] = []

    def keep(local: dict[str, Any], _: dict[str, Any]) -> None:
        if local["done"]:
            successes.append(float(local["info"].get("is_success", False)))

    evaluate_policy(policy, env, n_eval_episodes=env.num_envs, deterministic=False, callback=keep)
    return float(np.mean(successes))


class Probe(BaseCallback):
    """Every ``every`` env steps, the success of snapshots of the learner and of the actor."""

    def __init__(self, every: int, episodes: int, seed: int) -> None:
        super().__init__()
        self.every, self.next = every, every
        self.env = make_vec_env(ENV, n_envs=episodes, seed=seed + 10_000, vec_env_cls=DummyVecEnv)
        self.rows: list[tuple[int, float, float, float]] = []

    def _on_rollout_end(self) -> None:
        if self.num_timesteps < self.next:
            return
        self.next += self.every
        # Copies: the learner and distill threads go on updating their own parameters meanwhile.
        learner, actor = copy.deepcopy(self.model.learner), copy.deepcopy(self.model.policy)
        training = self.model.ep_success_buffer
        self.rows.append(
            (
                self.num_timesteps,
                success_rate(learner, self.env),
                success_rate(actor, self.env),
                float(np.mean(training)) if len(training) == training.maxlen else float("nan"),
            )
        )
        print(f"  {self.rows[-1][0]:>9,} steps  learner {self.rows[-1][1]:.2f}  actor {self.rows[-1][2]:.2f}")

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        self.env.close()


def first_at(rows: list[tuple[int, ...]], column: int, threshold: float) -> int | None:
    return next((row[0] for row in rows if row[column] >= threshold), None)


def baseline(stem: str, seeds: int) -> list[int | None]:
    """Figure 4's env steps to the threshold of a method, per seed, from its runs on disk."""
    return [
        json.loads((RESULTS / f"{stem}_seed{s}.json").read_text())["steps_to_threshold"] for s in range(seeds)
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=600_000, help="env steps per run")
    parser.add_argument("--every", type=int, default=25_000, help="env steps between probes")
    parser.add_argument("--episodes", type=int, default=64, help="episodes per probe and policy")
    parser.add_argument("--threshold", type=float, default=0.9)
    parser.add_argument("--out", type=Path, default=RESULTS / "learner_lag")
    args = parser.parse_args()
    th.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    params = hyperparams("ald", "cpu", ENV)
    runs = []
    for seed in range(args.seeds):
        env = make_vec_env(ENV, n_envs=params["n_envs"], seed=seed, vec_env_cls=DummyVecEnv)
        model, probe = (
            build("ald", env, params, seed, actors="vecenv"),
            Probe(args.every, args.episodes, seed),
        )
        try:
            model.learn(args.steps, callback=probe)
        finally:
            model.close()
        with open(args.out / f"seed{seed}.csv", "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["env_steps", "learner_success", "actor_success", "training_success_last100"])
            writer.writerows(probe.rows)
        runs.append(
            {
                "seed": seed,
                "learner": first_at(probe.rows, 1, args.threshold),
                "actor": first_at(probe.rows, 2, args.threshold),
                "actor_training_curve": first_at(probe.rows, 3, args.threshold),
            }
        )
        print(json.dumps(runs[-1]), flush=True)

    def median(values: list[int | None]) -> float | None:
        return None if None in values else statistics.median(values)

    summary = {
        "date": date.today().isoformat(),
        "machine": machine(),
        "command": "python experiments/learner_lag.py "
        + " ".join(f"--{k.replace('_', '-')} {v}" for k, v in vars(args).items() if k != "out"),
        "threshold": args.threshold,
        "every": args.every,
        "episodes": args.episodes,
        "runs": runs,
        "median": {
            key: median([r[key] for r in runs]) for key in ("learner", "actor", "actor_training_curve")
        },
        "figure4_median": {stem: median(baseline(stem, args.seeds)) for stem in ("ald", "vmpo-gtrxl")},
        "hyperparams": params,
    }
    (args.out / "learner_lag.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps({k: summary[k] for k in ("median", "figure4_median")}))


if __name__ == "__main__":
    main()
