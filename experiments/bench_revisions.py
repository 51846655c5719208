"""Throughput of ALD's CPU preset at two revisions of the code, side by side in one run.

    python experiments/bench_revisions.py --before 3408340 --steps 200000 --rounds 3 \\
        --out experiments/results/bench_pacing.json

checks out ``--before`` in a temporary git worktree and trains ALD with the CPU preset of
``experiments/ald_cpu.yml`` on IMaze-9 (32 in-process envs, one torch thread) for ``--steps`` env
steps, alternately with that revision and with this checkout, in rotating order, each run in its own
process. It reports the medians over rounds of ``time/learner_sps`` and ``time/distill_sps`` (agent
steps per working second of the learner and of the distill workers, the median over each run's log
rows) and of the end-to-end env steps per wall-clock second of ``learn()``, with after / before
ratios. Only ALD's public API and its logged keys are used, so any revision since the keys exist runs.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import date
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
KEYS = ("time/learner_sps", "time/distill_sps")


def train(steps: int, seed: int, out: Path) -> None:
    """One run with the revision on ``sys.path``; writes its figures to ``out`` as JSON."""
    import torch as th
    import yaml
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import DummyVecEnv

    import sb3_ald
    from sb3_ald.ald import ALD

    th.set_num_threads(1)
    params = yaml.safe_load((REPO / "experiments" / "ald_cpu.yml").read_text())["IMaze-9-v0"]
    n_envs = params.pop("n_envs")
    params.pop("n_timesteps")
    env = make_vec_env("IMaze-9-v0", n_envs=n_envs, seed=seed, vec_env_cls=DummyVecEnv)
    model = ALD(env=env, seed=seed, **params)
    logs = out.with_suffix("")
    model.set_logger(configure(str(logs), ["csv"]))
    began = time.perf_counter()
    model.learn(steps, log_interval=10)
    wall = time.perf_counter() - began
    with open(logs / "progress.csv") as file:
        rows = list(csv.DictReader(file))[1:]  # the first window includes start-up
    figures = {key: statistics.median(float(r[key]) for r in rows if r.get(key)) for key in KEYS}
    figures["env_steps_per_s"] = model.num_timesteps / wall
    figures["code"] = sb3_ald.__file__
    out.write_text(json.dumps(figures))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--before", required=True, help="the git revision to compare this checkout with")
    parser.add_argument("--steps", type=int, default=200_000)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--out", type=Path)
    parser.add_argument("--run-into", type=Path, help=argparse.SUPPRESS)  # one run, in a child process
    parser.add_argument("--seed", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.run_into:
        train(args.steps, args.seed, args.run_into)
        return

    from envs.bench import machine

    with tempfile.TemporaryDirectory() as scratch:
        before = Path(scratch) / "before"
        subprocess.run(
            ["git", "-C", str(REPO), "worktree", "add", "--detach", str(before), args.before], check=True
        )
        try:
            trees = {"before": before, "after": REPO}
            runs: dict[str, list[dict]] = {name: [] for name in trees}
            for round_ in range(args.rounds):
                order = list(trees) if round_ % 2 == 0 else list(trees)[::-1]
                for name in order:
                    out = Path(scratch) / f"{name}-{round_}.json"
                    env = {**os.environ, "PYTHONPATH": str(trees[name])}
                    command = [sys.executable, __file__, "--before", args.before, "--steps", str(args.steps)]
                    subprocess.run(
                        [*command, "--seed", str(round_), "--run-into", str(out)], env=env, check=True
                    )
                    runs[name].append(json.loads(out.read_text()))
                    print(f"round {round_} {name}: {runs[name][-1]}", flush=True)
        finally:
            subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(before)], check=True)

    figures = (*KEYS, "env_steps_per_s")
    medians = {name: {k: statistics.median(r[k] for r in rs) for k in figures} for name, rs in runs.items()}
    ratios = {k: medians["after"][k] / medians["before"][k] for k in figures}
    for key in figures:
        print(
            f"{key:22s} before {medians['before'][key]:>10,.0f}  after {medians['after'][key]:>10,.0f}  "
            f"after/before {ratios[key]:.2f}x"
        )
    if args.out:
        report = {
            "date": date.today().isoformat(),
            "machine": machine(),
            "command": "python experiments/bench_revisions.py " + " ".join(argv or sys.argv[1:]),
            "medians": medians,
            "after_over_before": ratios,
            "runs": runs,
        }
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=2) + "\n")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
