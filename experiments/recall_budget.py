"""Env steps ALD needs to recall a cue (tests/helpers.RecallEnv, delay 5) with the small-budget `default:`
entry of experiments/ald_cpu.yml, and with one gradient step per batch as in the paper: the numbers behind
tests/test_learning.py's small-budget ALD test.

    python experiments/recall_budget.py [--seeds 2] [--out experiments/results/recall_budget.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from datetime import date
from pathlib import Path

import torch as th

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from helpers import StopAtSuccess, small_budget_recall_model  # noqa: E402

from envs.bench import machine  # noqa: E402
from sb3_ald.ald import ALD  # noqa: E402

VARIANTS = {"default entry": {}, "1 gradient step per batch (paper)": {"n_epochs": 1}}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--budget", type=int, default=150_000, help="env steps at most per run")
    parser.add_argument("--out", type=Path, default=ROOT / "experiments" / "results" / "recall_budget.json")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    runs = []
    for name, overrides in VARIANTS.items():
        for seed in range(args.seeds):
            model = small_budget_recall_model(ALD, ROOT / "experiments" / "ald_cpu.yml", seed, **overrides)
            stop, began = StopAtSuccess(0.9), time.perf_counter()
            try:
                model.learn(args.budget, callback=stop)
            finally:
                model.close()
            runs.append(
                {
                    "variant": name,
                    "seed": seed,
                    "env_steps": model.num_timesteps,
                    "success": stop.success,
                    "seconds": round(time.perf_counter() - began, 1),
                }
            )
            print(json.dumps(runs[-1]), flush=True)
    record = {"date": date.today().isoformat(), "machine": machine(), "threshold": 0.9, "runs": runs}
    args.out.write_text(json.dumps(record, indent=2) + "\n")


if __name__ == "__main__":
    main()
