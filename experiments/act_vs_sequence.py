"""How far a GTrXL's step-by-step outputs (acting, evaluation) are from its sequence pass (training, runner).

    python experiments/act_vs_sequence.py --algo gtrxl-ppo --env PendulumNoVel-v1 --steps 100000

A Transformer-XL segment of T steps attends, at its step t, to the memory of ``mem_len`` states before the
segment and to all t steps of the segment before it: up to ``mem_len + t`` keys. Acting one step at a time
gives every step ``mem_len`` keys. Where T > 1 the two are different functions of the same parameters, and
the learner trains (and the runner computes V-trace's pi_target and distillation's teacher) with the longer
context, but acts and is evaluated with the shorter one. This trains the CPU entry (the learner inline),
then runs its GTrXL (the baseline's policy, or ALD's learner) over 4 rollouts of ``n_steps`` on fresh envs,
once step by step and once rollout by rollout as the runner does, and prints one JSON line (appended to
--out): the largest and mean gap in logits, and the share of steps whose log-probability of the sampled
action differs by more than 1e-4 (what ``train/rho_clipped`` counts as a clipped ratio).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th
from probe import append_record, build, parse_overrides

from sb3_ald.policies import RecurrentSequencePolicy

ALGOS = ("gtrxl-ppo", "ald")  # the models with a GTrXL
NOISE = 1e-4  # as sb3_ald.learning.ppo counts a clipped ratio
ROLLOUTS = 4


@th.no_grad()
def gap(
    model: RecurrentSequencePolicy,
    observations: th.Tensor,
    starts: th.Tensor,
    actions: th.Tensor,
    segment: int,
) -> dict:
    """Step-by-step against sequence passes of ``segment`` steps, each from the memory the last one left,
    over ``observations`` ``[T, B, ...]`` from a fresh memory (as the runner goes over rollouts)."""
    n_steps, n_envs = starts.shape
    state, stepped = model.initial_state(n_envs), []
    for t in range(n_steps):
        logits, state = model.act(observations[t], starts[t], state)
        stepped.append(logits)
    stepped = th.stack(stepped)
    state, passes = model.initial_state(n_envs), []
    for t in range(0, n_steps, segment):
        out = model.forward_sequence(observations[t : t + segment], starts[t : t + segment], state)
        passes.append(out.logits)
        state = out.state
    whole = th.cat(passes)
    dist = model.action_dist
    log_gap = (dist.log_prob(stepped, actions) - dist.log_prob(whole, actions)).abs()
    logit_gap = (stepped - whole).abs()
    fits = min(model.gtrxl.mem_len + 1, segment)  # the first segment's steps whose keys all fit in mem_len
    return {
        "logit_gap_max": float(logit_gap.max()),
        "logit_gap_mean": float(logit_gap.mean()),
        "logit_gap_max_where_keys_fit": float(logit_gap[:fits].max()),
        "log_prob_gap_over_1e-4": round(float((log_gap > NOISE).float().mean()), 4),
    }


def to_env(action: th.Tensor, space: gym.Space) -> np.ndarray:
    """A sampled action as the env takes it: a Box's clipped to its bounds, as SB3 clips."""
    if isinstance(space, gym.spaces.Box):
        return np.clip(action.numpy(), space.low, space.high)
    return action.numpy()


def main() -> None:
    parser = argparse.ArgumentParser(
        prog="python experiments/act_vs_sequence.py", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--algo", choices=ALGOS, default="gtrxl-ppo")
    parser.add_argument("--env", default="PendulumNoVel-v1")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=100_000, help="env steps trained first (0: as built)")
    parser.add_argument("--out", type=Path, default=Path("experiments/results/probes/act_vs_sequence.jsonl"))
    parser.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="constructor arguments (YAML)")
    args = parser.parse_args()
    overrides = parse_overrides(args.overrides)
    model, kwargs = build(args.algo, args.env, args.seed, overrides)
    if args.steps:
        model.learn(args.steps)
    gtrxl = model.learner if args.algo == "ald" else model.policy

    # ROLLOUTS rollouts of n_steps, the trained model acting, on the training env (its normalisation)
    segment, vec = kwargs["n_steps"], model.get_env()
    n_steps = ROLLOUTS * segment
    obs, rows, starts, actions = vec.reset(), [], [], []
    state, start = gtrxl.initial_state(vec.num_envs), th.ones(vec.num_envs)
    with th.no_grad():
        for _ in range(n_steps):
            tensor = th.as_tensor(obs, dtype=th.float32)
            logits, state = gtrxl.act(tensor, start, state)
            action = gtrxl.action_dist.sample(logits)
            rows.append(tensor)
            starts.append(start)
            actions.append(action)
            obs, _, dones, _ = vec.step(to_env(action, vec.action_space))
            start = th.as_tensor(dones, dtype=th.float32)
    model.close()
    run = {"algo": args.algo, "env": args.env, "seed": args.seed, "steps": args.steps, "overrides": overrides}
    measured = gap(gtrxl, th.stack(rows), th.stack(starts), th.stack(actions), segment)
    shape = {"n_steps": segment, "rollouts": ROLLOUTS, "mem_len": gtrxl.gtrxl.mem_len}
    append_record(args.out, {**run, **shape, **measured})


if __name__ == "__main__":
    main()
