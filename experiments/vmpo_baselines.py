"""Learning curves of the VMPO baselines (LSTM, GTrXL) on IMaze-9-v0, CPU preset, with a picture.

    python experiments/vmpo_baselines.py --seeds 0 1 2 --out experiments/results/IMaze-9-v0/vmpo

Runs each (policy, seed) one after the other so wall-clock times are comparable, logs the success
rate (mean of the last 100 episodes) after every rollout, and writes per-run CSVs, a JSON summary
with the env steps and wall seconds each run needed to reach the threshold, and a PNG of the curves
against env steps and against wall-clock.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from datetime import date
from pathlib import Path

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv

import sb3_ald  # noqa: F401
from envs.bench import machine
from sb3_ald.vmpo import VMPO

# The CPU preset: the paper's algorithm at a size two cores train in minutes; the paper's preset
# (lr 1e-4, batch 64, d_model 256, 8 heads x 32, memory 64) needs far more compute than that.
CPU_PRESET = {"n_steps": 20, "batch_size": 32, "learning_rate": 1e-3, "target_update_interval": 10}
POLICIES = {
    "vmpo-lstm": ("LstmPolicy", {"lstm_hidden_size": 32}),
    "vmpo-gtrxl": (
        "GTrXLPolicy",
        {"d_model": 64, "n_layers": 2, "n_heads": 4, "head_dim": 16, "mem_len": 32},
    ),
}


class SuccessCurve(BaseCallback):
    """Records (env steps, wall seconds, success rate) after each rollout; stops at the threshold."""

    def __init__(self, threshold: float, patience_steps: int) -> None:
        super().__init__()
        self.threshold, self.patience_steps = threshold, patience_steps
        self.rows: list[tuple[int, float, float]] = []
        self.reached_at: int | None = None

    def _on_training_start(self) -> None:
        self.began = time.perf_counter()

    def _on_rollout_end(self) -> None:
        buffer = self.model.ep_success_buffer
        if len(buffer) == buffer.maxlen:
            self.rows.append((self.num_timesteps, time.perf_counter() - self.began, float(np.mean(buffer))))
            if self.reached_at is None and self.rows[-1][2] >= self.threshold:
                self.reached_at = self.num_timesteps

    def _on_step(self) -> bool:
        return self.reached_at is None or self.num_timesteps < self.reached_at + self.patience_steps


def run(name: str, seed: int, args: argparse.Namespace) -> dict:
    policy, policy_kwargs = POLICIES[name]
    env = make_vec_env(args.env, n_envs=args.n_envs, seed=seed, vec_env_cls=DummyVecEnv)
    model = VMPO(policy, env, seed=seed, policy_kwargs=policy_kwargs, **CPU_PRESET)
    curve = SuccessCurve(args.threshold, args.patience)
    model.learn(args.steps, callback=curve)
    model.close()
    with open(args.out / f"{name}_seed{seed}.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["env_steps", "wall_s", "success_rate"])
        writer.writerows(curve.rows)
    hit = next(((s, w) for s, w, v in curve.rows if v >= args.threshold), (None, None))
    result = {"algo": name, "seed": seed, "steps_to_threshold": hit[0], "wall_s_to_threshold": hit[1]}
    print(json.dumps(result), flush=True)
    return result


def plot(results: list[dict], args: argparse.Namespace) -> None:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for i, name in enumerate(POLICIES):
        for r in (r for r in results if r["algo"] == name):
            rows = np.loadtxt(args.out / f"{name}_seed{r['seed']}.csv", delimiter=",", skiprows=1, ndmin=2)
            label = name if r["seed"] == args.seeds[0] else None
            axes[0].plot(rows[:, 0], rows[:, 2], color=f"C{i}", alpha=0.8, label=label)
            axes[1].plot(rows[:, 1], rows[:, 2], color=f"C{i}", alpha=0.8, label=label)
    for ax, xlabel in zip(axes, ("env steps", "wall-clock seconds"), strict=True):
        ax.axhline(args.threshold, color="grey", ls=":")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("success rate (last 100 episodes)")
        ax.legend()
    fig.suptitle(f"VMPO baselines on {args.env} (CPU preset, one line per seed)")
    fig.tight_layout()
    fig.savefig(args.out / "curves.png", dpi=100)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--env", default="IMaze-9-v0")
    parser.add_argument("--algos", nargs="+", default=list(POLICIES), choices=list(POLICIES))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument("--steps", type=int, default=3_000_000, help="env steps at most per run")
    parser.add_argument("--n-envs", type=int, default=32)
    parser.add_argument("--threshold", type=float, default=0.9)
    parser.add_argument("--patience", type=int, default=100_000, help="env steps to keep going after it")
    parser.add_argument("--out", type=Path, default=Path("experiments/results/IMaze-9-v0/vmpo"))
    argv = sys.argv[1:] if argv is None else argv
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    results = [run(name, seed, args) for name in args.algos for seed in args.seeds]
    summary = {
        "date": date.today().isoformat(),
        "machine": machine(),
        "command": "python experiments/vmpo_baselines.py " + " ".join(argv),
        "preset": CPU_PRESET,
        "policies": {name: POLICIES[name] for name in args.algos},
        "n_envs": args.n_envs,
        "threshold": args.threshold,
        "runs": results,
    }
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    plot(results, args)


if __name__ == "__main__":
    main()
