"""The performance figures of ``python -m sb3_ald.bench {actor,distill,envs,pool}`` (``learner`` is
:mod:`sb3_ald.bench.learner`'s).

- ``actor``: env steps per second of one actor at batch size 1 (one env, one torch thread,
  ``predict`` + ``env.step`` in a loop, as each of the paper's actor processes runs), per policy, per
  runtime of the exported LSTM actor (:mod:`sb3_ald.runtime`) and for sb3-contrib's RecurrentPPO;
  and the latency view: p50 / p99 microseconds of one acting step per runtime, without the env
  (:func:`bench_actors`, :func:`runtime_latencies`);
- ``distill``: agent steps distilled per second by N_D threads on the shared actor (:func:`bench_distill`);
- ``envs``: raw env steps per second of the paper's envs (:func:`bench_envs`);
- ``pool``: env steps per second that the main process takes from actor processes at batch 1 on an actor
  pool, with no learner, on local processes and on a local Ray cluster (when Ray is installed), and each
  pool's start-up time (:func:`bench_pool`).

Every candidate is timed for the same wall time in each round, rounds rotate the order, and medians
(and ratios) are reported, so figures taken side by side in one run on a noisy machine compare. The
command line and the printed tables are :mod:`sb3_ald.bench.cli`'s.
"""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th

from sb3_ald.policies import GTrXLPolicy, LstmPolicy

Predictor = Callable[[np.ndarray, Any, np.ndarray], tuple[np.ndarray, Any]]


def _ours(cls: type, env: gym.Env, **kwargs: Any) -> Predictor:
    policy = cls(env.observation_space, env.action_space, lambda _: 1e-4, **kwargs)
    return lambda obs, state, start: policy.predict(obs, state, start)


def _recurrent_ppo(env: gym.Env) -> Predictor:
    from sb3_contrib import RecurrentPPO

    model = RecurrentPPO("MlpLstmPolicy", env, policy_kwargs={"lstm_hidden_size": 32}, device="cpu")
    return lambda obs, state, start: model.predict(obs, state, start)


def _exported(fmt: str) -> Callable[[gym.Env], Predictor]:
    def make(env: gym.Env) -> Predictor:
        from sb3_ald.export import write_actor
        from sb3_ald.runtime import load_actor

        policy = LstmPolicy(env.observation_space, env.action_space, lambda _: 1e-4)
        with tempfile.TemporaryDirectory() as folder:
            actor = load_actor(write_actor(policy, Path(folder) / "actor", fmt), seed=0)
        return lambda obs, state, start: actor.step(obs, state, start)

    return make


RUNTIME_FORMATS = ("numpy", "onnx", "torchscript")

ACTORS: dict[str, Callable[[gym.Env], Predictor]] = {
    "LstmPolicy (32)": lambda env: _ours(LstmPolicy, env),
    **{f"LstmPolicy (32), exported, {fmt} runtime": _exported(fmt) for fmt in RUNTIME_FORMATS},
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
    lstm, numpy_sps = medians["LstmPolicy (32)"], medians["LstmPolicy (32), exported, numpy runtime"]
    recurrent_ppo = medians["sb3-contrib RecurrentPPO MlpLstmPolicy (32)"]
    return {
        "env": env_id,
        "median_sps": medians,
        "runs_sps": runs,
        "latency_us": runtime_latencies(envs["LstmPolicy (32)"], rounds),
        "ratios": {
            "numpy runtime / RecurrentPPO": numpy_sps / recurrent_ppo,
            "numpy runtime / LstmPolicy": numpy_sps / lstm,
            "LstmPolicy / RecurrentPPO": lstm / recurrent_ppo,
            "LstmPolicy / GTrXLPolicy (4 layers)": lstm / medians["GTrXLPolicy (4 layers)"],
            "LstmPolicy / GTrXLPolicy (2 layers)": lstm / medians["GTrXLPolicy (2 layers)"],
        },
    }


def runtime_latencies(env: gym.Env, rounds: int, n_steps: int = 5000) -> dict[str, dict[str, float]]:
    """p50 / p99 microseconds of one acting step of the LSTM actor at batch 1 per runtime, without the
    env; medians over rotating rounds."""
    from sb3_ald.actor_runtimes import TorchActor
    from sb3_ald.export import example_observation, write_actor
    from sb3_ald.runtime import latency_us, load_actor

    policy = LstmPolicy(env.observation_space, env.action_space, lambda _: 1e-4).requires_grad_(False)
    runtimes: dict[str, Any] = {"torch (LstmPolicy.act)": TorchActor(policy, seed=0)}
    with tempfile.TemporaryDirectory() as folder:
        for fmt in RUNTIME_FORMATS:
            runtimes[fmt] = load_actor(write_actor(policy, Path(folder) / "actor", fmt), seed=0)
    obs = example_observation(env.observation_space)
    runs: dict[str, list[dict[str, float]]] = {name: [] for name in runtimes}
    names = list(runtimes)
    for r in range(rounds):
        for name in names[r % len(names) :] + names[: r % len(names)]:
            runs[name].append(latency_us(runtimes[name], obs, n_steps=n_steps))
    return {
        name: {key: statistics.median(m[key] for m in measured) for key in ("p50_us", "p99_us")}
        for name, measured in runs.items()
    }


def _timed_rate(work: Callable[[], int], seconds: float) -> float:
    """Items per second of repeated `work()` calls (each returns its item count) over `seconds`."""
    work()
    items, began = 0, time.perf_counter()
    while time.perf_counter() - began < seconds:
        items += work()
    return items / (time.perf_counter() - began)


#: the learner distillation learns from: the CPU preset's GTrXL (d 64, 2 layers)
DISTILL_LEARNER = {"d_model": 64, "n_layers": 2, "n_heads": 4, "head_dim": 16, "mem_len": 32}


def bench_distill(env_id: str, seconds: float, workers: list[int], batch_size: int = 64) -> dict[str, Any]:
    from sb3_ald.ald import ALD

    rates = {}
    for n_workers in workers:
        env = gym.make(env_id)
        model = ALD(
            "LstmPolicy",
            env,
            n_distill_workers=n_workers,
            batch_size=batch_size,
            n_steps=20,
            seed=0,
            learner_policy_kwargs=DISTILL_LEARNER,
            target_dprl=None,
            async_learner=True,  # the workers run free beside a learner thread, as the paper's do
        )
        model.learn(batch_size * 20 * 2)  # fills the replay with real trajectories and runner targets
        distiller = model.distillation.distiller
        before, began = distiller.work.total_items, time.perf_counter()
        model.distillation.pacer.open()  # learn() closed it; target_dprl=None: the workers run free
        distiller.start()
        time.sleep(seconds)
        model.distillation.pacer.close()
        distiller.stop()
        rates[f"N_D = {n_workers}"] = (distiller.work.total_items - before) / (time.perf_counter() - began)
        model.close()
    return {"median_sps": rates}


def bench_envs(steps: int, rounds: int) -> dict[str, Any]:
    from envs import ENV_IDS
    from sb3_ald.paper_envs import steps_per_second

    runs = {env_id: [steps_per_second(env_id, steps, seed) for seed in range(rounds)] for env_id in ENV_IDS}
    return {"median_sps": {k: statistics.median(v) for k, v in runs.items()}, "runs_sps": runs}


def pool_steps_per_second(
    pool: Any, seconds: float, name: str, n_actors: int = 1, since: float | None = None
) -> tuple[float, float]:
    """Seconds from ``since`` (a ``perf_counter`` time; None: now) until ``n_actors`` actors of a started
    pool have each sent a trajectory, then the env steps per second it delivers over ``seconds``."""
    began = time.perf_counter() if since is None else since
    deadline, started = time.monotonic() + 300.0, set()
    while len(started) < n_actors:
        if time.monotonic() > deadline:
            raise TimeoutError(
                f"{n_actors - len(started)} actor(s) of the {name} pool sent nothing within 300 s"
            )
        if (trajectory := pool.next(1.0)) is not None:
            started.add(trajectory.actor_id)
    startup = time.perf_counter() - began
    steps, began = 0, time.perf_counter()
    while time.perf_counter() - began < seconds:
        if (trajectory := pool.next(0.1)) is not None:
            steps += trajectory.n_steps
    return startup, steps / (time.perf_counter() - began)


def bench_pool(env_id: str, seconds: float, rounds: int, n_actors: int) -> dict[str, Any]:
    import importlib.util

    from sb3_ald.actor import ActorSpec
    from sb3_ald.actor_pool import ActorPool, ProcessActorPool, start_method_server

    env = gym.make(env_id)
    policy = LstmPolicy(env.observation_space, env.action_space, lambda _: 1e-4)
    spec = ActorSpec(gym.spec(env_id), LstmPolicy, {}, env.observation_space, env.action_space, 20)
    kinds: dict[str, type[ActorPool]] = {"processes": ProcessActorPool}
    started_ray = False
    if importlib.util.find_spec("ray") is not None:
        import ray

        from sb3_ald.ray_pool import RayActorPool

        if not ray.is_initialized():
            # Ray nices its workers (15): on a busy machine they would starve, which is not the engine
            os.environ.setdefault("RAY_worker_niceness", "0")
            ray.init(address="local", include_dashboard=False, log_to_driver=False)  # this machine's CPUs
            started_ray = True
        kinds["ray"] = RayActorPool
    start_method_server()
    runs: dict[str, list[float]] = {kind: [] for kind in kinds}
    startup: dict[str, list[float]] = {kind: [] for kind in kinds}
    try:
        for round_ in range(rounds):
            order = list(kinds)[round_ % len(kinds) :] + list(kinds)[: round_ % len(kinds)]
            for kind in order:
                pool = kinds[kind](spec, n_actors, max_restarts=0, seed=round_)
                began = time.perf_counter()
                pool.start(policy.state_dict(), version=1)
                try:
                    started, sps = pool_steps_per_second(pool, seconds, kind, since=began)
                    startup[kind].append(started)
                    runs[kind].append(sps)
                finally:
                    pool.stop()
    finally:
        if started_ray:
            ray.shutdown()
    medians = {f"{kind} ({n_actors} actors)": statistics.median(v) for kind, v in runs.items()}
    result: dict[str, Any] = {
        "median_sps": medians,
        "runs_sps": runs,
        "startup_s": {kind: statistics.median(v) for kind, v in startup.items()},
    }
    if "ray" in runs:
        ratio = statistics.median(runs["processes"]) / statistics.median(runs["ray"])
        result["ratios"] = {"processes / ray": ratio}
    return result
