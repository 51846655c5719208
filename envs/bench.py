"""`python -m envs.bench`: raw env speed, stepping `env.unwrapped` with random actions on one core."""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from datetime import date
from pathlib import Path

import gymnasium as gym
import numpy as np

from . import ENV_IDS


def machine() -> str:
    """CPU model and core count, so a figure names the machine it came from."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return f"{line.split(':', 1)[1].strip()} ({os.cpu_count()} cores)"
    except OSError:
        pass
    return platform.processor() or platform.machine()


def steps_per_second(env_id: str, steps: int, seed: int = 0) -> float:
    """Time `steps` steps of the bare env (resetting at episode ends); actions are drawn beforehand."""
    env = gym.make(env_id).unwrapped
    actions = np.random.default_rng(seed).integers(env.action_space.n, size=steps).tolist()
    env.reset(seed=seed)
    step, reset = env.step, env.reset
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = step(action)
        if terminated or truncated:
            reset()
    return steps / (time.perf_counter() - start)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m envs.bench", description=__doc__)
    parser.add_argument("--envs", nargs="+", default=list(ENV_IDS), choices=ENV_IDS)
    parser.add_argument("--steps", type=int, default=200_000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out", type=Path, help="write the figures as JSON here")
    args = parser.parse_args(argv)

    results = {}
    for env_id in args.envs:
        runs = [steps_per_second(env_id, args.steps, seed) for seed in range(args.repeats)]
        results[env_id] = {"median_sps": statistics.median(runs), "runs_sps": runs}
        print(f"{env_id:16s} {statistics.median(runs):>12,.0f} steps/s (median of {args.repeats})")
    if args.out:
        report = {
            "date": date.today().isoformat(),
            "machine": machine(),
            "steps": args.steps,
            "envs": results,
        }
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=2) + "\n")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
