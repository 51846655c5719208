"""Reproduce the paper's comparison: ALD against the LSTM, GTrXL and Asymm. AC baselines.

    python experiments/reproduce.py --env IMaze-9-v0 --algos ald vmpo-lstm vmpo-gtrxl asymmetric \\
        --seeds 3 --preset cpu

Runs every (algorithm, seed) one after the other, so wall-clock times are comparable, and writes to
``experiments/results/<env>/``: one CSV per run (env steps, wall seconds, mean return and success
rate over the last 100 episodes, after every rollout), ``summary.json``, ``table.md`` (env steps and
wall-clock to the success threshold, actor SPS and learner idle per method: the paper's figure 1
table) and two figures: ``comparison.png`` (success against env steps and against wall-clock, mean
and range over seeds) and ``seeds.png`` (one line per seed).

``--actors processes`` (or ``ray``) runs every method on the actor pool instead: ``--n-actors``
actor processes at batch 1, each with its own env and actor copy, as in the paper; results go to
``experiments/results/<env>-<actors>/``. ``--time-limit`` stops a run that has not reached the threshold
after that many seconds (the GTrXL baseline's batch-1 actors are slow).

Presets: ``paper`` runs each method's ``experiments/<file>.yml`` (appendix A: 30 actor processes at
batch 1, batch 64, lr 1e-4, GTrXL d 256, N_D 8), ``cpu`` its ``<file>_cpu.yml``, what two cores train
in minutes (32 envs stepped in-process, batch 32, lr 1e-3, GTrXL d 64, N_D 1 at DpRL 2: seed 0 reached
0.9 success in 47 s at DpRL 2, 69 s at DpRL 4), with one torch thread per op (threads contend on two
cores otherwise). ``--actors`` overrides the files' choice of actors.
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

import numpy as np
import torch as th
import yaml
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

import sb3_ald  # noqa: F401
from envs.bench import machine
from sb3_ald.actor_pool import ACTOR_KINDS, start_method_server
from sb3_ald.ald import ALD
from sb3_ald.vmpo import VMPO

LABELS = {"ald": "ALD", "vmpo-lstm": "LSTM", "vmpo-gtrxl": "GTrXL", "asymmetric": "Asymm. AC"}


# Each method's hyperparameters come from its rl-zoo3 file: experiments/<file>.yml (paper) or <file>_cpu.yml.
FILES = {
    "ald": (ALD, "ald"),
    "vmpo-lstm": (VMPO, "vmpo"),
    "vmpo-gtrxl": (VMPO, "vmpo_gtrxl"),
    "asymmetric": (VMPO, "asymmetric"),
}
ALGOS = tuple(FILES)
EXPERIMENTS = Path(__file__).resolve().parent


def hyperparams(algo: str, preset: str, env_id: str) -> dict[str, Any]:
    """The experiment file's entry for the env (what ``python -m sb3_ald.train -conf`` would use)."""
    suffix = "_cpu" if preset == "cpu" else ""
    return yaml.safe_load((EXPERIMENTS / f"{FILES[algo][1]}{suffix}.yml").read_text())[env_id]


def build(algo: str, env: Any, params: dict[str, Any], seed: int, **overrides: Any) -> VMPO:
    kwargs = {k: v for k, v in params.items() if k not in ("n_envs", "n_timesteps")}
    return FILES[algo][0](env=env, seed=seed, **{**kwargs, **overrides})


class Curve(BaseCallback):
    """Records the learning curve after each rollout, prints progress, stops after the threshold."""

    def __init__(
        self,
        name: str,
        threshold: float,
        patience: int,
        time_limit: float | None = None,
        print_every: int = 100_000,
    ) -> None:
        super().__init__()
        self.name, self.threshold, self.patience, self.print_every = name, threshold, patience, print_every
        self.time_limit = time_limit
        self.timed_out = False
        self.rows: list[tuple[int, float, float, float]] = []
        self.reached: tuple[int, float] | None = None

    def _on_training_start(self) -> None:
        self.began = time.perf_counter()
        self.next_print = self.print_every

    def _on_rollout_end(self) -> None:
        successes, episodes = self.model.ep_success_buffer, self.model.ep_info_buffer
        if len(successes) < successes.maxlen:
            return
        wall = time.perf_counter() - self.began
        success = float(np.mean(successes))
        self.rows.append((self.num_timesteps, wall, float(np.mean([e["r"] for e in episodes])), success))
        if self.reached is None and success >= self.threshold:
            self.reached = (self.num_timesteps, wall)
        if self.num_timesteps >= self.next_print:
            self.next_print += self.print_every
            print(
                f"  {self.name}: {self.num_timesteps:>9,} steps  {wall:6.0f} s  success {success:.2f}",
                flush=True,
            )

    def _on_step(self) -> bool:
        if self.time_limit is not None and time.perf_counter() - self.began > self.time_limit:
            self.timed_out = self.reached is None
            return False
        return self.reached is None or self.num_timesteps < self.reached[0] + self.patience


def run(algo: str, seed: int, args: argparse.Namespace) -> dict[str, Any]:
    params = hyperparams(algo, args.preset, args.env)
    if algo == "ald" and args.target_dprl is not None:
        params["target_dprl"] = args.target_dprl
    if args.actors == "vecenv":
        # In-process envs for the CPU preset: these envs take microseconds, subprocess pipes far more.
        vec_env_cls = DummyVecEnv if args.preset == "cpu" else SubprocVecEnv
        env = make_vec_env(args.env, n_envs=params["n_envs"], seed=seed, vec_env_cls=vec_env_cls)
        model = build(algo, env, params, seed, actors="vecenv")
    else:
        n_actors = args.n_actors or params["n_envs"]
        model = build(algo, args.env, params, seed, actors=args.actors, n_envs=n_actors)
    curve = Curve(f"{algo} seed {seed}", args.threshold, args.patience, args.time_limit)
    began = time.perf_counter()
    try:
        model.learn(args.steps, callback=curve)
    finally:
        model.close()
    wall = time.perf_counter() - began
    with open(args.out / f"{algo}_seed{seed}.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["env_steps", "wall_s", "return", "success"])
        writer.writerows(curve.rows)
    acting, learner = model._acting_time, model._learner
    result = {
        "algo": algo,
        "seed": seed,
        "env_steps": model.num_timesteps,
        "wall_s": wall,
        "steps_to_threshold": curve.reached and curve.reached[0],
        "wall_s_to_threshold": curve.reached and curve.reached[1],
        "time_limited": curve.timed_out,
        # batched acting: env steps per second of acting; an actor pool: per CPU second of one actor
        "actor_sps": acting.total_items / max(acting.total_seconds, 1e-9),
        "env_sps": model.num_timesteps / wall,
        "learner_busy": learner.work.total_seconds / wall,
        "learner_idle": learner.starved.total_seconds / wall,  # waiting for data
        "learner_paced": learner.paced.total_seconds / wall,  # ALD: waiting for the distill workers
        "final_success": curve.rows[-1][3] if curve.rows else None,
    }
    print(json.dumps(result), flush=True)
    return result


def _median(values: list[float | None]) -> float | None:
    values = [v for v in values if v is not None]
    return statistics.median(values) if values else None


def table(results: list[dict[str, Any]], args: argparse.Namespace) -> str:
    """The comparison as markdown: medians over seeds (runs that missed the threshold say so)."""
    to = f"to {args.threshold} success"
    lines = [
        f"| method | env steps {to} | wall-clock s {to} | actor SPS | env steps/s | learner idle "
        "| learner waits for distillation |",
        "|---|---|---|---|---|---|---|",
    ]
    for algo in args.algos:
        runs = [r for r in results if r["algo"] == algo]
        reached = [r for r in runs if r["steps_to_threshold"] is not None]
        limit = f" in {args.time_limit:.0f} s" if args.time_limit else ""
        missed = (
            f" ({len(runs) - len(reached)} of {len(runs)} seeds missed{limit})"
            if len(reached) < len(runs)
            else ""
        )
        steps, wall = (
            _median([r["steps_to_threshold"] for r in runs]),
            _median([r["wall_s_to_threshold"] for r in runs]),
        )
        paced = _median([r["learner_paced"] for r in runs]) if algo == "ald" else None
        lines.append(
            f"| {LABELS[algo]} | {f'{steps / 1e6:.2f}M' if steps else 'not reached'}{missed} "
            f"| {f'{wall:.0f}' if wall else '-'} | {_median([r['actor_sps'] for r in runs]):,.0f} "
            f"| {_median([r['env_sps'] for r in runs]):,.0f} "
            f"| {100 * _median([r['learner_idle'] for r in runs]):.0f}% "
            f"| {f'{100 * paced:.0f}%' if paced is not None else '-'} |"
        )
    return "\n".join(lines) + "\n"


def acting(args: argparse.Namespace) -> str:
    if args.actors == "vecenv":
        return "batched acting over a VecEnv"
    n_actors = args.n_actors or "preset's n_envs"
    return f"{n_actors} {'actor processes' if args.actors == 'processes' else 'Ray actors'} at batch 1"


def plot(results: list[dict[str, Any]], args: argparse.Namespace) -> None:
    import matplotlib.pyplot as plt

    curves = {
        (r["algo"], r["seed"]): np.loadtxt(
            args.out / f"{r['algo']}_seed{r['seed']}.csv", delimiter=",", skiprows=1, ndmin=2
        )
        for r in results
    }
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for column, xlabel in ((0, "env steps"), (1, "wall-clock seconds")):
        ax = axes[column]
        for i, algo in enumerate(args.algos):
            runs = [c for (a, _), c in curves.items() if a == algo and len(c)]
            if not runs:
                continue
            grid = np.linspace(0, min(c[-1, column] for c in runs), 200)
            ys = np.stack([np.interp(grid, c[:, column], c[:, 3]) for c in runs])
            ax.plot(grid, ys.mean(0), color=f"C{i}", label=LABELS[algo])
            ax.fill_between(grid, ys.min(0), ys.max(0), color=f"C{i}", alpha=0.2)
        ax.axhline(args.threshold, color="grey", ls=":")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("success rate (last 100 episodes)")
        ax.legend()
    fig.suptitle(
        f"{args.env}, {args.preset} preset, {acting(args)}: mean and range over {len(args.seed_list)} seeds"
    )
    fig.tight_layout()
    fig.savefig(args.out / "comparison.png", dpi=100)

    fig, axes = plt.subplots(
        1, len(args.algos), figsize=(3.2 * len(args.algos), 3), sharey=True, squeeze=False
    )
    for ax, algo in zip(axes[0], args.algos, strict=True):
        for (a, seed), c in curves.items():
            if a == algo and len(c):
                ax.plot(c[:, 0], c[:, 3], label=f"seed {seed}")
        ax.set_title(LABELS[algo])
        ax.set_xlabel("env steps")
    axes[0][0].set_ylabel("success rate")
    axes[0][0].legend()
    fig.tight_layout()
    fig.savefig(args.out / "seeds.png", dpi=100)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--env", default="IMaze-9-v0")
    parser.add_argument("--algos", nargs="+", default=list(ALGOS), choices=ALGOS)
    parser.add_argument("--seeds", type=int, default=3, help="number of seeds (0 .. n-1)")
    parser.add_argument("--steps", type=int, default=3_000_000, help="env steps at most per run")
    parser.add_argument("--preset", choices=("cpu", "paper"), default="cpu")
    parser.add_argument("--threshold", type=float, default=0.9)
    parser.add_argument(
        "--patience", type=int, default=100_000, help="env steps to go on after the threshold"
    )
    parser.add_argument("--target-dprl", type=float, help="ALD's DpRL ratio, instead of the preset's")
    parser.add_argument(
        "--actors", choices=ACTOR_KINDS, help="who steps the envs (default: the experiment files' actors)"
    )
    parser.add_argument("--n-actors", type=int, help="actor count of a pool (default: the preset's n_envs)")
    parser.add_argument("--time-limit", type=float, help="wall-clock seconds at most per run")
    parser.add_argument(
        "--out", type=Path, help="default: experiments/results/<env>, or <env>-<actors> with an actor pool"
    )
    argv = sys.argv[1:] if argv is None else argv
    args = parser.parse_args(argv)
    if args.actors is None:  # the paper preset runs actor processes, the CPU preset batched acting
        kinds = {hyperparams(algo, args.preset, args.env).get("actors", "vecenv") for algo in args.algos}
        args.actors = kinds.pop() if len(kinds) == 1 else "vecenv"
    pool = "" if args.actors == "vecenv" else f"-{args.actors}"
    args.out = args.out or Path("experiments/results") / f"{args.env}{pool}"
    args.out.mkdir(parents=True, exist_ok=True)
    args.seed_list = list(range(args.seeds))
    if args.preset == "cpu":
        th.set_num_threads(1)  # two cores: intra-op threads only contend with the worker threads
    if args.actors == "processes":
        start_method_server()
    if args.actors == "ray":
        import ray

        if not ray.is_initialized():
            ray.init(include_dashboard=False)  # a local cluster of this machine's CPUs

    results = [run(algo, seed, args) for algo in args.algos for seed in args.seed_list]
    summary = {
        "date": date.today().isoformat(),
        "machine": machine(),
        "command": "python experiments/reproduce.py " + " ".join(argv),
        "preset": args.preset,
        "actors": args.actors,
        "n_actors": args.n_actors,
        "hyperparams": {algo: hyperparams(algo, args.preset, args.env) for algo in args.algos},
        "threshold": args.threshold,
        "runs": results,
    }
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    markdown = table(results, args)
    (args.out / "table.md").write_text(markdown)
    print(markdown)
    plot(results, args)


if __name__ == "__main__":
    main()
