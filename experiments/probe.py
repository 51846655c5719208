"""One seed of a method's CPU entry with overrides, evaluated as `bench external` evaluates: a quick probe.

    python experiments/probe.py --algo vmpo --env PendulumNoVel-v1 --steps 100000 \\
        learner_objective=ppo n_epochs=10 n_minibatches=8 n_steps=128

The entry is the V-MPO CPU preset's (`ald_cpu.yml` or `vmpo_cpu.yml`; `--algo ald-ppo`: ALD with PPO's,
`ald_ppo_cpu.yml`; `--algo gtrxl-ppo`: the GTrXL-PPO baseline's, `vmpo_gtrxl_ppo_cpu.yml`) with the overrides
on top, the learner inline (one result per seed). It prints one JSON line (appended to --out): the
deterministic return over 20 episodes on an env seeded apart, the wall-clock, and the objective's statistics
averaged over the last 50 steps that logged them (PPO: clip fraction, approx KL to the target and its closed
form, the share of V-trace's ratios clipped, entropy; V-MPO: its KL to the target, the temperature eta, the
top half's effective sample size; ALD: the actor's KL to its teacher at each distill step).
With --eval-learner, ALD's learner is evaluated on the same episodes too: the gap to the actor is what
distillation loses.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import yaml
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecNormalize

from sb3_ald import ALD, VMPO
from sb3_ald.bench import external
from sb3_ald.preset import constructor_kwargs, load_preset, normalize_kwargs
from sb3_ald.registry import register_envs

#: the objective's statistics a line keeps (those it logged): PPO's, then V-MPO's (kl: categorical; kl_mean,
#: kl_cov: the Gaussian's trust-region parts)
STATS = (
    "train/clip_fraction", "train/approx_kl", "train/kl_target", "train/rho_clipped", "train/entropy",
    "train/kl", "train/kl_mean", "train/kl_cov", "train/eta", "train/top_ess",
)  # fmt: skip
#: --algo -> (bench external's method, the preset family): the V-MPO entries, ALD's PPO entries, or the
#: GTrXL-PPO baseline's
FAMILIES = {
    "ald": ("ald", "ald"),
    "ald-ppo": ("ald-ppo", "ald_ppo"),
    "vmpo": ("vmpo-lstm", "vmpo"),
    "gtrxl-ppo": ("gtrxl-ppo", "vmpo_gtrxl_ppo"),
}


def _last_means(history: list[dict[str, float]], keys: tuple[str, ...], n: int = 50) -> dict[str, float]:
    """The mean of each of ``keys`` over the last ``n`` records that logged it."""
    means = {}
    for key in keys:
        values = [record[key] for record in history if key in record][-n:]
        if values:
            means[key] = round(sum(values) / len(values), 4)
    return means


def _run_summary(history: list[dict[str, float]]) -> dict[str, float]:
    """Over the whole run: the median KL to the target per step, and the Gaussian's std early and late
    (whether the policy narrows)."""
    summary = {}
    kls = sorted(s["train/kl_target"] for s in history if "train/kl_target" in s)
    if kls:
        summary["kl_target_median"] = round(kls[len(kls) // 2], 4)
    stds = [s["train/std"] for s in history if "train/std" in s]
    if stds:
        summary["std_first_50"] = round(sum(stds[:50]) / len(stds[:50]), 3)
        summary["std_last_50"] = round(sum(stds[-50:]) / len(stds[-50:]), 3)
    return summary


def build(algo: str, env_id: str, seed: int, overrides: dict[str, Any]) -> tuple[ALD | VMPO, dict[str, Any]]:
    """The CPU entry of ``algo`` on ``env_id`` with ``overrides`` on top (``"lin_"`` schedules read as rl-zoo3
    reads them; ``n_envs`` sets the number of envs, ``normalize`` the VecNormalize as an entry's does), on the
    bench's envs and normalisation, the learner inline; and its constructor arguments."""
    register_envs(env_id)
    method, family = FAMILIES[algo]
    config = external.settings(method, env_id)
    entry = {**load_preset(family, "cpu", env_id), **overrides}  # read as the bench reads an entry
    env = external.make_envs(env_id, config["wrapper"], entry.get("n_envs", config["n_envs"]), seed)
    normalize = normalize_kwargs(entry)
    if normalize is not None:
        env = VecNormalize(env, **normalize)
    kwargs = constructor_kwargs(entry)
    kwargs.pop("n_envs", None)
    cls = ALD if algo.startswith("ald") else VMPO
    return cls(env=env, seed=seed, async_learner=False, **kwargs), kwargs


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``KEY=VALUE`` arguments, each value read as YAML (so write 0.0005: YAML reads 5e-4 as a string)."""
    return {key: yaml.safe_load(value) for key, value in (item.split("=", 1) for item in items)}


def append_record(path: Path, record: dict[str, Any]) -> None:
    """Print ``record`` with today's date as one JSON line and append it to ``path``."""
    line = json.dumps({**record, "date": time.strftime("%Y-%m-%d")})
    print(line, flush=True)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        f.write(line + "\n")


def probe(algo: str, env_id: str, seed: int, steps: int, eval_learner: bool = False, **overrides) -> dict:
    config = external.settings(FAMILIES[algo][0], env_id)
    model, _ = build(algo, env_id, seed, overrides)
    history: list[dict[str, float]] = []
    model.objective.stats.listeners.append(history.append)
    distilled: list[dict[str, float]] = []  # ALD: how far each distill step finds the actor from its teacher
    if isinstance(model, ALD):
        model.distillation.distiller.stats.listeners.append(distilled.append)
    began = time.perf_counter()
    model.learn(steps)
    wall = time.perf_counter() - began
    test_envs = external.make_envs(env_id, config["wrapper"], 1, seed + 1000)  # seeded apart
    eval_env = external.with_training_statistics(test_envs, model.get_env())
    mean, _ = evaluate_policy(model, eval_env, n_eval_episodes=20, deterministic=True)
    learner = {}
    if eval_learner and isinstance(model, ALD):  # the learner on the same episodes: what distillation loses
        eval_env.seed(seed + 1000)
        learner_mean, _ = evaluate_policy(model.learner, eval_env, n_eval_episodes=20, deterministic=True)
        learner = {"eval_learner_deterministic": round(float(learner_mean), 2)}
    model.close()
    eval_env.close()
    stats = _last_means(history, STATS)
    stats.update(_last_means(distilled, ("train/distill_policy_kl",)))
    actor = {"eval_deterministic": round(float(mean), 2)}
    return {"algo": algo, "env": env_id, "seed": seed, "steps": steps, "overrides": overrides,
            **actor, **learner, "wall_s": round(wall), **stats, **_run_summary(history)}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(prog="python experiments/probe.py", description=__doc__.split("\n")[0])
    parser.add_argument("--algo", choices=list(FAMILIES), default="ald")
    parser.add_argument("--env", default="CartPoleNoVel-v1")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--eval-learner", action="store_true", help="ALD: evaluate the learner too")
    parser.add_argument("--out", type=Path, default=Path("experiments/results/ppo/probes.jsonl"))
    parser.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="constructor arguments (YAML)")
    args = parser.parse_args()
    overrides = parse_overrides(args.overrides)
    append_record(args.out, probe(args.algo, args.env, args.seed, args.steps, args.eval_learner, **overrides))


if __name__ == "__main__":
    main()
