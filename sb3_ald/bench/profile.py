"""Where each second of a training run goes: ``python -m sb3_ald.bench profile``.

    python -m sb3_ald.bench profile [--env CartPoleNoVel-v1] [--algo ald] [--steps 30000] \\
        [--learner-objective vmpo] [--out experiments/results/profile]

The run is the CPU preset's entry for the env (``from_preset("cpu", env)``), learning inline
(``async_learner=False``, and ALD distilling inline too: ``n_distill_workers=0``) so that every component
runs in the main thread, one after the other, under Python's profiler; the seconds of each component are
the cumulative times of the functions that do it:

- ``env``: the envs' own steps (``VecEnv.step``, VecNormalize included);
- ``acting``: the acting copy's forward passes and the rollout's bookkeeping (the rest of ``collect``);
- ``runner``: the target over each rollout (``Runner.prepare``);
- ``learner forward``: the objective's loss, the learner's forward pass included;
- ``learner backward + optimizer``: the backward pass, clipping, the guard and the optimizer step;
- ``distillation``: the distill steps (ALD);
- ``logging``: ``dump_logs``;
- ``other``: everything else (callbacks, batching, the profiler's own cost).

The profiler slows Python's own calls, not torch's kernels; the shares, not the seconds, compare.
Two runs without the profiler give the wall-clock: synchronous (``async_learner=False``, as the external
bench trains, ALD distilling beside each update), and with the learner in its own thread
(``async_learner=True``), with what that thread did (busy, idle for want of data, waiting on the distill
workers). The result also says which of the two the default (``async_learner="auto"``) picks for the entry.
"""

from __future__ import annotations

import cProfile
import json
import pstats
import time
from collections.abc import Callable
from datetime import date
from pathlib import Path
from typing import Any

from sb3_ald.paper_envs import machine
from sb3_ald.threads import learner_thread_pays


def _components() -> dict[str, tuple[Callable[..., Any], ...]]:
    """Each component and the functions whose cumulative time it is."""
    from stable_baselines3.common.vec_env import VecEnv

    from sb3_ald.algorithm import LearnerAlgorithm
    from sb3_ald.distill import Distiller
    from sb3_ald.learning.objective import VMPOObjective
    from sb3_ald.learning.ppo import PPOObjective
    from sb3_ald.learning.runner import Runner
    from sb3_ald.learning.step import GuardedStep

    return {
        "env": (VecEnv.step,),
        "runner": (Runner.prepare,),
        "learner forward": (VMPOObjective.loss, PPOObjective.loss),
        "learner backward + optimizer": (GuardedStep.apply,),
        "distillation": (Distiller.step,),
        "logging": (LearnerAlgorithm.dump_logs,),
    }


def _cumulative(stats: pstats.Stats, functions: tuple[Callable[..., Any], ...]) -> float:
    """The cumulative seconds of these functions (none of which calls another)."""
    keys = {(f.__code__.co_filename, f.__code__.co_firstlineno, f.__name__) for f in functions}
    return sum(row[3] for key, row in stats.stats.items() if key in keys)  # type: ignore[attr-defined]


def _build(algo: str, env_id: str, seed: int, **overrides: Any) -> Any:
    from sb3_ald import ALD, VMPO

    cls = ALD if algo == "ald" else VMPO
    return cls.from_preset("cpu", env_id, seed=seed, **overrides)


def _timed_learn(model: Any, steps: int, profiler: cProfile.Profile | None = None) -> float:
    """Seconds of one ``learn(steps)`` (under ``profiler`` if given); the model is closed after it."""
    began = time.perf_counter()
    try:
        if profiler is None:
            model.learn(steps)
        else:
            profiler.runcall(model.learn, steps)
    finally:
        model.close()
    return time.perf_counter() - began


def profile_run(
    env_id: str, algo: str, steps: int, seed: int = 0, learner_objective: str | None = None
) -> dict[str, Any]:
    """Seconds per component of one inline run under the profiler, and the wall-clock of a threaded one."""
    overrides: dict[str, Any] = {} if learner_objective is None else {"learner_objective": learner_objective}
    inline = {"n_distill_workers": 0} if algo == "ald" else {}
    profiler = cProfile.Profile()
    model = _build(algo, env_id, seed, async_learner=False, **inline, **overrides)
    total = _timed_learn(model, steps, profiler)
    stats = pstats.Stats(profiler)
    from sb3_ald.acting import PoolActing, VecEnvActing

    seconds = {name: _cumulative(stats, functions) for name, functions in _components().items()}
    seconds["acting"] = _cumulative(stats, (VecEnvActing.collect, PoolActing.collect)) - seconds["env"]
    seconds["other"] = total - sum(seconds.values())
    synchronous_wall = _timed_learn(_build(algo, env_id, seed, async_learner=False, **overrides), steps)
    model = _build(algo, env_id, seed, async_learner=True, **overrides)
    wall = _timed_learn(model, steps)
    update_steps = model.batch_size * model.n_steps
    default_in_thread = learner_thread_pays(model.actors, model.device, update_steps)  # what "auto" picks
    loop = model.learner_loop
    return {
        "env": env_id,
        "algo": algo,
        "learner_objective": model.learner_objective,
        "env_steps": steps,
        "profiled_s": total,
        "components_s": seconds,
        "synchronous_wall_s": synchronous_wall,
        "threaded_wall_s": wall,
        "default_learns_in_thread": default_in_thread,
        "threaded_learner": {
            "busy_s": loop.work.total_seconds,
            "idle_s": loop.starved.total_seconds,  # waiting for rollouts
            "paced_s": loop.paced.total_seconds,  # ALD: waiting for the distill workers
        },
        "n_updates": model.n_updates,
        "date": date.today().isoformat(),
        "machine": machine(),
    }


def markdown(result: dict[str, Any]) -> str:
    """One run's seconds per component, as a table."""
    total = result["profiled_s"]
    head = f"{result['algo']} ({result['learner_objective']}) on {result['env']}"
    lines = [
        f"{head}, {result['env_steps']:,} env steps, {result['machine']}, {result['date']}",
        "",
        "| component | seconds (inline, profiled) | share |",
        "|---|---|---|",
    ]
    for name, seconds in sorted(result["components_s"].items(), key=lambda item: -item[1]):
        lines.append(f"| {name} | {seconds:.1f} | {seconds / total:.0%} |")
    learner = result["threaded_learner"]
    default = "in its thread" if result["default_learns_in_thread"] else "inline"
    lines += [
        f"| total | {total:.1f} | 100% |",
        "",
        f"Synchronous, without the profiler: {result['synchronous_wall_s']:.1f} s. Threaded "
        f"(`async_learner=True`), without the profiler: {result['threaded_wall_s']:.1f} s; the learner "
        f"thread busy {learner['busy_s']:.1f} s, idle {learner['idle_s']:.1f} s, waiting on the distill "
        f"workers {learner['paced_s']:.1f} s; {result['n_updates']} updates. The default "
        f'(`async_learner="auto"`) learns {default} here.',
    ]
    return "\n".join(lines) + "\n"


def bench_profile(
    env_id: str, algo: str, steps: int, out: Path, learner_objective: str | None = None
) -> dict[str, Any]:
    """Profile one run and write ``<out>/<env>_<algo>[_<objective>].json`` and ``.md``."""
    result = profile_run(env_id, algo, steps, learner_objective=learner_objective)
    out.mkdir(parents=True, exist_ok=True)
    stem = out / f"{env_id}_{algo}{'' if learner_objective is None else '_' + learner_objective}"
    stem.with_suffix(".json").write_text(json.dumps(result, indent=2) + "\n")
    text = markdown(result)
    stem.with_suffix(".md").write_text(text)
    print(text)
    return result
