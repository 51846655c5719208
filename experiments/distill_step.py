"""What a distill step's forward and backward cost on an entry's replay samples, against another tree's code.

    python experiments/distill_step.py --env ENV [--against /path/to/older/checkout] [--rounds 30]

The model is the env's CPU preset ALD entry, inline, after three rollouts; the samples are eight draws of
its distill batch from the replay. A step here is ``DistillStep.gradients``: the actor's forward over a
sample, the distillation loss and its gradients, without the Adam step. With ``--against``, the actor runs
as that tree's ``LstmPolicy`` (from its ``sb3_ald/policies.py``) and as this tree's, alternating round by
round in one process, after a check of how far apart their losses and gradients are (bit for bit, or the
largest difference). One
torch thread, medians of the rounds; one line per run goes to experiments/results/distill/distill_step.jsonl.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import statistics
import subprocess
import time
from datetime import date
from pathlib import Path
from typing import Any

import torch as th

from sb3_ald import ALD
from sb3_ald.paper_envs import machine


def older_lstm_policy(tree: Path) -> type:
    """That tree's ``LstmPolicy`` (its module's own imports come from this tree)."""
    spec = importlib.util.spec_from_file_location("older_policies", tree / "sb3_ald" / "policies.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.LstmPolicy


def commit_of(tree: Path) -> str:
    """The tree's commit, or its path where it is not a git checkout."""
    command = ["git", "-C", str(tree), "rev-parse", "--short", "HEAD"]
    found = subprocess.run(command, capture_output=True, text=True)
    return found.stdout.strip() or str(tree)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="popgym-NoisyPositionOnlyCartPoleEasy-v0")
    parser.add_argument("--against", type=Path, default=None)
    parser.add_argument("--rounds", type=int, default=30)
    parser.add_argument("--out", type=Path, default=Path("experiments/results/distill/distill_step.jsonl"))
    args = parser.parse_args()
    th.set_num_threads(1)
    model = ALD.from_preset(
        "cpu", args.env, seed=0, async_learner=False, actors="vecenv", distill_in="threads"
    )
    model.learn(3 * model.n_envs * model.n_steps)
    distiller = model.distillation.distiller
    step = distiller.compute
    samples = [distiller.replay.sample(distiller.batch_size) for _ in range(8)]
    versions = {"this tree": type(step.actor)}
    if args.against is not None:
        versions["against"] = older_lstm_policy(args.against)

    def forward_backward(version: str, sample: Any) -> list[th.Tensor]:
        step.actor.__class__ = versions[version]
        loss, _, _, grads = step.gradients(sample)
        return [loss, *(g for g in grads if g is not None)]

    difference = None
    if args.against is not None:
        pairs = [
            pair
            for sample in samples
            for pair in zip(*(forward_backward(v, sample) for v in versions), strict=True)
        ]
        difference = max((x - y).abs().max().item() for x, y in pairs)
    ms: dict[str, list[float]] = {version: [] for version in versions}
    for _ in range(3):  # warm up
        for version in versions:
            forward_backward(version, samples[0])
    for round_ in range(args.rounds):
        for version in list(versions)[:: 1 if round_ % 2 else -1]:
            began = time.perf_counter()
            for sample in samples:
                forward_backward(version, sample)
            ms[version].append((time.perf_counter() - began) / len(samples) * 1e3)
    step.actor.__class__ = versions["this tree"]
    record: dict[str, Any] = {
        "env": args.env,
        "distill_batch_size": distiller.batch_size,
        "resets_per_sample": [int(s.episode_starts.any(dim=1).sum()) for s in samples],
        "ms_this_tree": round(statistics.median(ms["this tree"]), 3),
    }
    if args.against is not None:
        ratios = [old / new for old, new in zip(ms["against"], ms["this tree"], strict=True)]
        record |= {
            "against": commit_of(args.against),
            "ms_against": round(statistics.median(ms["against"]), 3),
            "speedup_median_of_rounds": round(statistics.median(ratios), 3),
            "bit_identical": difference == 0.0,
            "max_difference": difference,
        }
    record |= {"rounds": args.rounds, "machine": machine(), "date": date.today().isoformat()}
    print(json.dumps(record))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with args.out.open("a") as f:
        f.write(json.dumps(record) + "\n")


if __name__ == "__main__":
    main()
