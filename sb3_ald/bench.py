"""`python -m sb3_ald.bench actor`: env steps per second of one actor at batch size 1.

One env, one torch thread, ``predict`` + ``env.step`` in a loop, as each of the paper's actor
processes runs. Every predictor is timed for the same wall time in each round, rounds rotate the
order, and the medians (and their ratios) are reported, so figures taken side by side in one run
on a noisy shared machine stay comparable.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable
from datetime import date
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th

from envs.bench import machine
from sb3_ald.policies import GTrXLPolicy, LstmPolicy

Predictor = Callable[[np.ndarray, Any, np.ndarray], tuple[np.ndarray, Any]]


def _ours(cls: type, env: gym.Env, **kwargs: Any) -> Predictor:
    policy = cls(env.observation_space, env.action_space, lambda _: 1e-4, **kwargs)
    return lambda obs, state, start: policy.predict(obs, state, start)


def _recurrent_ppo(env: gym.Env) -> Predictor:
    from sb3_contrib import RecurrentPPO

    model = RecurrentPPO("MlpLstmPolicy", env, policy_kwargs={"lstm_hidden_size": 32}, device="cpu")
    return lambda obs, state, start: model.predict(obs, state, start)


ACTORS: dict[str, Callable[[gym.Env], Predictor]] = {
    "LstmPolicy (32)": lambda env: _ours(LstmPolicy, env),
    "GTrXLPolicy (2 layers)": lambda env: _ours(GTrXLPolicy, env, n_layers=2),
    "GTrXLPolicy (4 layers)": lambda env: _ours(GTrXLPolicy, env, n_layers=4),
    "sb3-contrib RecurrentPPO MlpLstmPolicy (32)": _recurrent_ppo,
}


def actor_sps(predict: Predictor, env: gym.Env, seconds: float, warmup: int = 20) -> float:
    """Env steps per second of `predict` + `env.step` over about `seconds` of wall time."""
    obs, _ = env.reset(seed=0)
    state, start = None, np.ones(1, dtype=bool)

    def step() -> None:
        nonlocal obs, state
        action, state = predict(obs, state, start)
        obs, _, terminated, truncated, _ = env.step(action)
        start[0] = terminated or truncated
        if start[0]:
            obs, _ = env.reset()

    for _ in range(warmup):
        step()
    steps, began = 0, time.perf_counter()
    while time.perf_counter() - began < seconds:
        step()
        steps += 1
    return steps / (time.perf_counter() - began)


def bench_actors(env_id: str, seconds: float, rounds: int) -> dict[str, Any]:
    th.set_num_threads(1)
    envs = {name: gym.make(env_id) for name in ACTORS}
    predictors = {name: make(envs[name]) for name, make in ACTORS.items()}
    runs: dict[str, list[float]] = {name: [] for name in ACTORS}
    names = list(ACTORS)
    for r in range(rounds):
        for name in names[r % len(names) :] + names[: r % len(names)]:
            runs[name].append(actor_sps(predictors[name], envs[name], seconds))
    medians = {name: statistics.median(v) for name, v in runs.items()}
    lstm = medians["LstmPolicy (32)"]
    return {
        "env": env_id,
        "median_sps": medians,
        "runs_sps": runs,
        "ratios": {
            "LstmPolicy / RecurrentPPO": lstm / medians["sb3-contrib RecurrentPPO MlpLstmPolicy (32)"],
            "LstmPolicy / GTrXLPolicy (4 layers)": lstm / medians["GTrXLPolicy (4 layers)"],
            "LstmPolicy / GTrXLPolicy (2 layers)": lstm / medians["GTrXLPolicy (2 layers)"],
        },
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="what", required=True)
    actor = sub.add_parser("actor", help="batch-1 actor SPS per policy, with sb3-contrib's RecurrentPPO")
    actor.add_argument("--env", default="IMaze-9-v0")
    actor.add_argument("--seconds", type=float, default=2.0, help="wall time per predictor per round")
    actor.add_argument("--rounds", type=int, default=5)
    actor.add_argument("--out", type=Path, help="write the figures as JSON here")
    args = parser.parse_args(argv)

    result = bench_actors(args.env, args.seconds, args.rounds)
    print(f"Actor env steps/s at batch 1 on {args.env} (median of {args.rounds} rounds, 1 torch thread)")
    for name, sps in result["median_sps"].items():
        print(f"  {name:45s} {sps:>10,.0f}")
    for name, ratio in result["ratios"].items():
        print(f"  {name:45s} {ratio:>10.1f}x")
    if args.out:
        report = {
            "date": date.today().isoformat(),
            "machine": machine(),
            "command": "actor",
            **vars(args),
            **result,
        }
        report["out"] = str(args.out)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=2, default=str) + "\n")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
