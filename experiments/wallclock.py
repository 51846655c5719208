"""Wall-clock of CPU preset entries side by side: each candidate trains the same env steps, in rotating order.

    python experiments/wallclock.py --env CartPoleNoVel-v1 --steps 30000 --rounds 2 \\
        ald ald:async_learner=false vmpo vmpo:torch_threads=2

A candidate is ``ald`` or ``vmpo`` (``from_preset("cpu", env)``, as users build it), with ``key=value``
constructor overrides after a colon, comma-separated (YAML values). Every round runs each candidate once,
the order rotating from round to round, so that a machine's load drifts over all of them alike; the
medians and their ratios to the first candidate go to ``--out`` (JSON and a markdown table).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from datetime import date
from pathlib import Path

import yaml

from sb3_ald import ALD, VMPO
from sb3_ald.paper_envs import machine
from sb3_ald.registry import register_envs


def parse(candidate: str) -> tuple[str, dict]:
    algo, _, rest = candidate.partition(":")
    if algo not in ("ald", "vmpo"):
        raise SystemExit(f"a candidate is ald or vmpo, with :key=value,... overrides; got {candidate!r}")
    overrides = {k: yaml.safe_load(v) for k, v in (item.split("=", 1) for item in rest.split(",") if item)}
    return algo, overrides


def one_run(candidate: str, env_id: str, steps: int, seed: int) -> float:
    algo, overrides = parse(candidate)
    model = (ALD if algo == "ald" else VMPO).from_preset("cpu", env_id, seed=seed, **overrides)
    began = time.perf_counter()
    try:
        model.learn(steps)
    finally:
        model.close()
    return time.perf_counter() - began


def table(walls: dict[str, list[float]], head: str) -> str:
    """Medians, each round, and each candidate's ratio to the first."""
    medians = {c: statistics.median(w) for c, w in walls.items()}
    first = next(iter(walls))
    lines = [head, "", f"| candidate | wall-clock s (median) | each round | vs `{first}` |"]
    lines.append("|---|---|---|---|")
    for c, w in walls.items():
        rounds = " / ".join(f"{x:.1f}" for x in w)
        lines.append(f"| `{c}` | {medians[c]:.1f} | {rounds} | {medians[c] / medians[first]:.2f}x |")
    return "\n".join(lines) + "\n"


def main() -> None:
    summary = __doc__.split("\n")[0]
    parser = argparse.ArgumentParser(prog="python experiments/wallclock.py", description=summary)
    parser.add_argument("candidates", nargs="+")
    parser.add_argument("--env", default="CartPoleNoVel-v1")
    parser.add_argument("--steps", type=int, default=30_000)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("experiments/results/wallclock"))
    args = parser.parse_args()
    register_envs(args.env)
    walls: dict[str, list[float]] = {c: [] for c in args.candidates}
    for r in range(args.rounds):
        shift = r % len(args.candidates)
        for candidate in args.candidates[shift:] + args.candidates[:shift]:
            walls[candidate].append(one_run(candidate, args.env, args.steps, args.seed))
            print(json.dumps({"round": r, "candidate": candidate, "wall_s": round(walls[candidate][-1], 1)}))
    today = date.today().isoformat()
    head = f"{args.env}, {args.steps:,} env steps, seed {args.seed}, {args.rounds} rounds, {machine()}"
    head += f", {today}"
    text = table(walls, head)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    stem = args.out / f"{args.env}_{today}"
    record = {"env": args.env, "steps": args.steps, "walls": walls, "machine": machine(), "date": today}
    stem.with_suffix(".json").write_text(json.dumps(record, indent=2) + "\n")
    stem.with_suffix(".md").write_text(text)


if __name__ == "__main__":
    main()
