"""The actor pool: actors at batch 1 in their own processes (and on Ray), faults, SB3's contract."""

import dataclasses
import logging
import os
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from helpers import (
    CLOSING_ID,
    DEADLINE_S,
    FAILING_ID,
    RECALL_ID,
    SPACES_ID,
    Interrupt,
    StopAtSuccess,
    VersionCheck,
    alive,
    children,
    hold_lock,
    read_parameters,
    wait_until,
    worker_threads,
)
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback, EvalCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor

import sb3_ald  # noqa: F401
from sb3_ald.actor import ActorLoop, ActorSpec, numpy_state, torch_state, trajectory_batch
from sb3_ald.actor_pool import ActorPoolError, ProcessActorPool, SharedParameters, process_context
from sb3_ald.ald import ALD
from sb3_ald.bench.step_count import STEPS_KEY, register_counted
from sb3_ald.policies import AsymmetricPolicy, GTrXLPolicy, LstmPolicy
from sb3_ald.ray_pool import RayActorPool
from sb3_ald.vmpo import VMPO

SMALL_GTRXL = dict(d_model=32, n_layers=1, n_heads=2, head_dim=16, mem_len=16)
TESTS = Path(__file__).resolve().parent


def spec(policy_class=LstmPolicy, policy_kwargs=None, env_id="IMaze-9-v0", n_steps=20) -> ActorSpec:
    env = gym.make(env_id)
    return ActorSpec(
        gym.spec(env_id), policy_class, policy_kwargs or {}, env.observation_space, env.action_space, n_steps
    )


def closing_spec(tmp_path: Path, **env_kwargs) -> ActorSpec:
    """Actors on ClosingRecallEnv, which appends its process id to tmp_path / "closed" when closed."""
    env = gym.make(RECALL_ID)
    env_spec = dataclasses.replace(
        gym.spec(CLOSING_ID), kwargs={"closed": str(tmp_path / "closed"), **env_kwargs}
    )
    return ActorSpec(env_spec, LstmPolicy, {}, env.observation_space, env.action_space, n_steps=8)


def recall_policy() -> LstmPolicy:
    env = gym.make(RECALL_ID)
    return LstmPolicy(env.observation_space, env.action_space, lambda _: 0)


def closed_by(tmp_path: Path) -> list[int]:
    """The process ids that closed a ClosingRecallEnv, once per close."""
    path = tmp_path / "closed"
    return [int(line) for line in path.read_text().split()] if path.exists() else []


def next_from(pool, actor_id: int, version: int | None = None, incarnation: int | None = None):
    """The next trajectory from this actor (with these parameters, from this incarnation), skipping others."""
    found = []

    def arrived() -> bool:
        trajectory = pool.next(0.1)
        if trajectory is not None and trajectory.actor_id == actor_id:
            if version in (None, trajectory.version) and incarnation in (None, trajectory.incarnation):
                found.append(trajectory)
        return bool(found)

    # actors may take seconds to start on a busy machine
    wait_until(
        arrived,
        DEADLINE_S,
        f"no trajectory from actor {actor_id} (parameters {version}, start {incarnation})",
    )
    return found[0]


def make_ald(n_envs: int = 2, **kwargs) -> ALD:
    kwargs = {
        "n_steps": 8,
        "batch_size": 4,
        "seed": 0,
        "learner_policy_kwargs": SMALL_GTRXL,
        "n_distill_workers": 1,
        "actors": "processes",
        **kwargs,
    }
    return ALD("LstmPolicy", kwargs.pop("env", "IMaze-9-v0"), n_envs=n_envs, **kwargs)


def make_vmpo(policy: str = "LstmPolicy", env="IMaze-9-v0", **kwargs) -> VMPO:
    kwargs = {"n_envs": 2, "n_steps": 8, "batch_size": 4, "seed": 0, "actors": "processes", **kwargs}
    return VMPO(policy, env, **kwargs)


class Steps(BaseCallback):
    """Records what each on_step call sees."""

    def __init__(self) -> None:
        super().__init__()
        self.infos: list[int] = []
        self.actor_ids: set[int] = set()

    def _on_step(self) -> bool:
        self.infos.append(len(self.locals["infos"]))
        self.actor_ids.add(self.locals["actor_id"])
        assert self.num_timesteps == self.n_calls
        return True


class Kill(BaseCallback):
    """Kills an actor process with SIGKILL once `after` env steps have passed."""

    def __init__(self, after: int) -> None:
        super().__init__()
        self.after, self.killed = after, False

    def _on_step(self) -> bool:
        if not self.killed and self.num_timesteps > self.after:
            os.kill(self.model.acting.pool.pids[0], signal.SIGKILL)
            self.killed = True
        return True


# ---------------------------------------------------------------------- the actor itself
@pytest.mark.parametrize(
    "policy_class, policy_kwargs",
    # memory as long as both trajectories, so one sequence call sees what each step saw
    [(LstmPolicy, {}), (GTrXLPolicy, {**SMALL_GTRXL, "mem_len": 80}), (AsymmetricPolicy, {})],
)
def test_an_actor_trajectory_is_what_the_sequence_model_computes(policy_class, policy_kwargs):
    actor = ActorLoop(spec(policy_class, policy_kwargs, n_steps=40), actor_id=3, seed=0)
    first, second = actor.rollout(), actor.rollout()
    for trajectory in (first, second):
        assert trajectory.actor_id == 3 and trajectory.observations.shape == (41, 3, 9)
        # the next trajectory starts where this one ended
        starts, dones = trajectory.episode_starts, trajectory.dones
        np.testing.assert_array_equal(starts[1:], dones)
    np.testing.assert_array_equal(first.observations[-1], second.observations[0])
    batch = trajectory_batch([second], th.device("cpu"))
    full_state = actor.policy.join_state(
        batch.initial_state, actor.policy.split_state(actor.policy.initial_state(1))[1]
    )
    with th.no_grad():
        out = actor.policy.forward_sequence(batch.observations[:40], batch.episode_starts[:40], full_state)
    th.testing.assert_close(out.logits, batch.behaviour_logits, atol=1e-5, rtol=1e-4)


def test_an_actor_reports_episodes_like_a_vec_env(monkeypatch):
    actor = ActorLoop(spec(n_steps=500), actor_id=0, seed=0)
    clock = iter([10.0, 12.5])  # the CPU clock read before and after the trajectory
    monkeypatch.setattr(time, "thread_time", lambda: next(clock))
    trajectory = actor.rollout()
    done_infos = [info for info, done in zip(trajectory.infos, trajectory.dones, strict=True) if done]
    assert done_infos, "IMaze-9 episodes end within 500 random steps"
    for info in done_infos:
        assert {"episode", "terminal_observation", "TimeLimit.truncated", "is_success"} <= set(info)
    assert trajectory.cpu_seconds == 2.5


def test_states_round_trip_through_numpy():
    for policy in (
        LstmPolicy(spec().observation_space, spec().action_space, lambda _: 0),
        GTrXLPolicy(spec().observation_space, spec().action_space, lambda _: 0, **SMALL_GTRXL),
        AsymmetricPolicy(
            spec().observation_space, spec().action_space, lambda _: 0, critic_kwargs=SMALL_GTRXL
        ),
    ):
        state = policy.initial_state(1)
        back = torch_state(numpy_state(state))
        assert type(back) is type(state)
        for a, b in zip(th.utils._pytree.tree_leaves(state), th.utils._pytree.tree_leaves(back), strict=True):
            th.testing.assert_close(a, b)


def test_shared_parameters_reach_an_actor_whole_and_versioned():
    actor = ActorLoop(spec(), actor_id=0, seed=0)
    other = LstmPolicy(spec().observation_space, spec().action_space, lambda _: 0)
    ctx = process_context()
    shared, lock = SharedParameters(actor.policy.state_dict(), version=1, ctx=ctx), ctx.Lock()
    shared.read_into(actor, lock)
    assert actor.version == 1
    shared.write(other.state_dict(), version=2, readers=[(lock, lambda: True)])
    shared.read_into(actor, lock)
    assert actor.version == 2
    for name, value in other.state_dict().items():
        th.testing.assert_close(actor.policy.state_dict()[name], value)


def test_concurrent_publishes_never_reach_a_reader_half_written():
    ctx = process_context()
    tensors = {f"w{i}": th.zeros(100_000) for i in range(4)}  # big enough that a copy takes a while
    shared = SharedParameters(tensors, version=0, ctx=ctx)
    lock, stop, counts = ctx.Lock(), ctx.Event(), ctx.RawArray("q", 2)
    reader = ctx.Process(target=read_parameters, args=(shared, lock, stop, counts), daemon=True)
    reader.start()
    version = 0

    def publish() -> None:
        nonlocal version
        version += 1
        shared.write(
            {k: th.full_like(v, version) for k, v in tensors.items()}, version, [(lock, reader.is_alive)]
        )

    try:
        wait_until(
            lambda: counts[0] >= 50 or not reader.is_alive(),
            DEADLINE_S,
            "the reader loaded too little",
            publish,
        )
    finally:
        stop.set()
        reader.join(DEADLINE_S)
    assert reader.exitcode == 0, "the reader failed"
    assert counts[0] >= 50 and counts[1] == 0, f"{counts[1]} of {counts[0]} loads were torn"


def test_a_reader_killed_holding_its_lock_does_not_block_the_writer():
    ctx = process_context()
    shared = SharedParameters({"w": th.zeros(3)}, version=1, ctx=ctx)
    lock, held = ctx.Lock(), ctx.Event()
    reader = ctx.Process(target=hold_lock, args=(lock, held), daemon=True)
    reader.start()
    assert held.wait(DEADLINE_S), "the reader never took its lock"
    two = {"w": th.full((3,), 2.0)}
    writer = threading.Thread(target=shared.write, args=(two, 2, [(lock, reader.is_alive)]))
    writer.start()
    os.kill(reader.pid, signal.SIGKILL)
    writer.join(DEADLINE_S)
    assert not writer.is_alive(), "the writer still waits for the lock of a dead reader"
    reader.join()
    check = VersionCheck()
    shared.read_into(check, ctx.Lock())  # the replacement's reader, with a lock of its own
    assert (check.version, check.torn) == (2, 0)


# ---------------------------------------------------------------------- the process pool
def test_a_pool_replaces_a_killed_actor_and_counts_what_it_lost(caplog):
    pool = ProcessActorPool(spec(), n_actors=2, max_restarts=1, seed=0)
    policy = LstmPolicy(spec().observation_space, spec().action_space, lambda _: 0)
    pool.start(policy.state_dict(), version=1)
    try:
        assert next_from(pool, 0, version=1).incarnation == 0
        victim = pool.pids[0]
        os.kill(victim, signal.SIGKILL)
        with caplog.at_level(logging.WARNING, logger="sb3_ald"):
            wait_until(
                lambda: pool.restarts > 0,
                DEADLINE_S,
                "the killed actor was not replaced",
                lambda: pool.next(0.1),
            )
        assert "actor 0 died" in caplog.text and "exit code -9" in caplog.text
        assert victim not in pool.pids and len(pool.pids) == 2
        # at most the trajectory it was stepping (or holding for want of a credit) is lost
        assert 0 <= pool.lost_steps <= spec().n_steps
        pool.publish(policy.state_dict(), version=2)
        assert next_from(pool, 0, version=2).incarnation == 1  # the replacement, with the new parameters
        assert next_from(pool, 1, version=2).incarnation == 0
    finally:
        pool.stop()
    assert children() == []


def test_actor_processes_close_their_envs_when_they_fail_or_stop(tmp_path):
    # one actor breaks at its 12th step (both may, if they get there together)
    pool = ProcessActorPool(closing_spec(tmp_path, fail_at=12, once=str(tmp_path / "failed")), 2, 2, seed=0)
    pool.start(recall_policy().state_dict(), 1)
    try:
        first = pool.pids
        wait_until(lambda: pool.restarts > 0, DEADLINE_S, "no actor broke", lambda: pool.next(0.1))
        failed = set(first) - set(pool.pids)
        assert failed and failed <= set(closed_by(tmp_path)), "a failed actor left its env open"
        for actor_id in range(2):  # every actor has built its env before the pool stops
            next_from(pool, actor_id, incarnation=pool._incarnations[actor_id])
        last = pool.pids
    finally:
        pool.stop()
    closes = closed_by(tmp_path)
    assert sorted(closes) == sorted(set(first) | set(last)), "each actor closes its env once"


def test_actors_stop_by_themselves_when_their_main_process_is_killed():
    main = subprocess.Popen(
        [sys.executable, "-c", "from helpers import run_a_pool_until_killed; run_a_pool_until_killed(2)"],
        cwd=TESTS,
        stdout=subprocess.PIPE,
        text=True,
    )
    pids: list[int] = []
    try:
        wait_until(
            lambda: bool(select.select([main.stdout], [], [], 0.1)[0]),
            DEADLINE_S,
            "the main never reported its actors",
        )
        pids = [int(pid) for pid in main.stdout.readline().split()]
        assert len(pids) == 2, "the main process failed before its actors ran"
        main.kill()  # SIGKILL; left unreaped a while, as a zombie whose pid still exists
        wait_until(
            lambda: not any(alive(pid) for pid in pids),
            DEADLINE_S,
            "actors outlived their killed main process",
        )
    finally:
        main.kill()
        main.wait()
        for pid in pids:
            if alive(pid):
                os.kill(pid, signal.SIGKILL)


def test_processes_learn_with_sb3_semantics(tmp_path):
    model = make_ald(n_envs=3)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    steps = Steps()
    eval_env = Monitor(gym.make("IMaze-9-v0"))
    callbacks = [
        steps,
        EvalCallback(eval_env, eval_freq=400, n_eval_episodes=2, log_path=str(tmp_path)),
        CheckpointCallback(save_freq=600, save_path=str(tmp_path), name_prefix="ald"),
    ]
    model.learn(1200, callback=callbacks, log_interval=1, progress_bar=True)
    assert model.num_timesteps >= 1200 and model.num_timesteps == steps.n_calls
    assert set(steps.infos) == {1} and steps.actor_ids == {0, 1, 2}
    assert model.get_env().num_envs == 1 and model.n_actors == 3
    assert model.n_updates > 0 and model.distillation.distiller.steps > 0
    assert (tmp_path / "evaluations.npz").exists() and (tmp_path / "ald_600_steps.zip").exists()
    header = (tmp_path / "progress.csv").read_text().splitlines()[0].split(",")
    for key in (
        "rollout/success_rate",
        "time/actor_sps",
        "time/actor_sps_sum",
        "train/policy_lag",
        "train/policy_lag_max",
        "actors/restarts",
        "actors/lost_steps",
        "time/learner_idle",
    ):
        assert key in header
    assert children() == [] and worker_threads() == []
    mean_return, _ = evaluate_policy(model, model.get_env(), n_eval_episodes=2)
    assert np.isfinite(mean_return)


class SentVersions(BaseCallback):
    """Records, at each env step, the version of the parameters the actor pool last sent."""

    def __init__(self) -> None:
        super().__init__()
        self.versions: list[int] = []

    def _on_step(self) -> bool:
        self.versions.append(self.model.acting.version)
        return True


@pytest.mark.parametrize("policy, policy_kwargs", [("LstmPolicy", {}), ("GTrXLPolicy", SMALL_GTRXL)])
def test_vmpo_baselines_run_on_actor_processes(policy, policy_kwargs):
    model = make_vmpo(policy, policy_kwargs=policy_kwargs, target_update_interval=1)
    before = {k: v.clone() for k, v in model.policy.state_dict().items()}
    sent = SentVersions()
    model.learn(800, callback=sent)
    assert model.n_updates > 0 and max(sent.versions) > 0  # the actors got the learner's parameters
    assert any(not th.equal(v, model.policy.state_dict()[k]) for k, v in before.items())
    assert children() == []


def test_save_and_load_keep_the_actor_pool(tmp_path):
    model = make_ald(n_envs=2)
    model.learn(300)
    model.save(tmp_path / "ald")
    loaded = ALD.load(tmp_path / "ald", env=gym.make("IMaze-9-v0"))
    assert loaded.actors == "processes" and loaded.n_actors == 2
    loaded.learn(300, reset_num_timesteps=False)
    assert loaded.num_timesteps >= 600 and children() == []


def test_a_killed_actor_is_replaced_and_training_goes_on(caplog):
    model = make_ald(n_envs=2)
    with caplog.at_level(logging.WARNING, logger="sb3_ald"):
        model.learn(3000, callback=Kill(after=500))
    assert model.num_timesteps >= 3000
    assert "actor 0 died" in caplog.text
    assert children() == [] and worker_threads() == []


def test_an_env_that_raises_once_is_replaced(tmp_path, caplog):
    env = gym.make(FAILING_ID, fail_at=30, once=str(tmp_path / "failed"))
    model = make_vmpo(env=env)
    with caplog.at_level(logging.WARNING, logger="sb3_ald"):
        model.learn(1000)
    assert (tmp_path / "failed").exists() and model.num_timesteps >= 1000
    assert "FailingRecallEnv broke on purpose" in caplog.text
    assert children() == []


def test_actors_that_keep_failing_stop_learn_with_their_error():
    model = make_ald(env=gym.make(FAILING_ID, fail_at=5), max_actor_restarts=2)
    with pytest.raises(ActorPoolError, match=r"(?s)max_actor_restarts=2.*FailingRecallEnv broke on purpose"):
        model.learn(5000)
    assert children() == [] and worker_threads() == []


def test_keyboard_interrupt_leaves_no_actor_process():
    model = make_ald(n_envs=2)
    with pytest.raises(KeyboardInterrupt):
        model.learn(10_000, callback=Interrupt(after=200))
    assert children() == [] and worker_threads() == []
    model.learn(200)  # and the model can learn again
    model.close()
    assert children() == []


def test_a_learner_failure_stops_the_actors(monkeypatch):
    model = make_ald(n_envs=2)

    def broken(*args):
        raise RuntimeError("learner broke")

    monkeypatch.setattr(model.objective, "update", broken)
    with pytest.raises(RuntimeError, match="learner broke"):
        model.learn(10_000)
    assert children() == [] and worker_threads() == []


@pytest.mark.slow  # a learning run (about 40 s); the Ray pool's learning test stays in the default suite
def test_the_pool_learns_to_recall():
    """As tests/test_learning.py's recall test, with the trajectories from 4 actor processes."""
    model = VMPO(
        "LstmPolicy", RECALL_ID, n_envs=4, learning_rate=3e-3, batch_size=16, seed=0, actors="processes"
    )
    stop = StopAtSuccess(0.9)
    model.learn(300_000, callback=stop)
    assert stop.success >= 0.9, f"success {stop.success:.2f} after {model.num_timesteps} steps"
    assert children() == []


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"actors": "threads"}, "actors must be one of"),
        ({"actors": "processes", "max_actor_restarts": -1}, "max_actor_restarts"),
        ({"actors": "processes", "vec_env_cls": object}, "vec_env_cls applies to actors='vecenv'"),
    ],
)
def test_bad_arguments_fail_before_anything_starts(kwargs, message):
    with pytest.raises(ValueError, match=message):
        VMPO("LstmPolicy", "IMaze-9-v0", **kwargs)
    assert children() == []


def test_an_env_without_a_spec_is_refused_for_actor_processes():
    from helpers import RecallEnv

    with pytest.raises(ValueError, match=r"actors='processes' needs an env id or an env made by gym\.make"):
        VMPO("LstmPolicy", RecallEnv(), actors="processes")


def test_ray_missing_names_the_extra(monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: real(name, *a) if name != "ray" else None
    )
    with pytest.raises(ImportError, match=r"sb3-ald\[ray\]"):
        ALD("LstmPolicy", "IMaze-9-v0", actors="ray")


# ---------------------------------------------------------------------- Ray
@pytest.fixture(scope="module")
def ray_cluster():
    ray = pytest.importorskip("ray")
    # Ray nices its workers (15), which a loaded CI machine starves for minutes
    os.environ.setdefault("RAY_worker_niceness", "0")
    # Ray's workers import the test envs' module too
    tests = str(Path(__file__).resolve().parent)
    ray.init(
        address="local",  # a new cluster, whatever /tmp/ray remembers of an earlier one
        num_cpus=2,
        include_dashboard=False,
        log_to_driver=False,
        runtime_env={"env_vars": {"PYTHONPATH": tests}},
    )
    yield ray
    ray.shutdown()


class KillRayActor(BaseCallback):
    def __init__(self, after: int) -> None:
        super().__init__()
        self.after, self.handles = after, None

    def _on_step(self) -> bool:
        if self.handles is None and self.num_timesteps > self.after:
            import ray

            self.handles = self.model.acting.pool.handles
            ray.kill(self.handles[0])
        return True


def test_ray_actors_learn_survive_a_kill_and_end_with_learn(ray_cluster, caplog):
    model = make_ald(n_envs=2, actors="ray")
    kill = KillRayActor(after=300)
    with caplog.at_level(logging.WARNING, logger="sb3_ald"):
        model.learn(2000, callback=kill)
    assert model.num_timesteps >= 2000 and model.n_updates > 0
    assert "actor 0 died" in caplog.text
    for handle in kill.handles:  # the pool's actors at the time of the kill, and their replacement
        with pytest.raises(ray_cluster.exceptions.RayActorError):
            ray_cluster.get(handle.__ray_ready__.remote(), timeout=30)
    assert worker_threads() == []


def test_ray_actors_carry_dict_observations_and_gaussian_actions(ray_cluster):
    model = make_ald(env=gym.make(SPACES_ID, obs="dict", act="box"), actors="ray")
    model.learn(48)
    assert model.num_timesteps >= 48 and model.n_updates > 0
    assert worker_threads() == []


@pytest.mark.slow
def test_ray_actors_that_keep_failing_stop_learn_with_their_error(ray_cluster):
    model = make_vmpo(env=gym.make(FAILING_ID, fail_at=5), actors="ray", max_actor_restarts=1)
    with pytest.raises(ActorPoolError, match=r"(?s)max_actor_restarts=1.*FailingRecallEnv broke on purpose"):
        model.learn(5000)
    assert worker_threads() == []


def test_ray_actors_trajectories_arrive_in_order_when_the_driver_lags(ray_cluster, tmp_path):
    counted_id = register_counted("IMaze-9-v0", str(tmp_path))  # each step's info has the env's count
    env = gym.make(counted_id)
    spaces = (env.observation_space, env.action_space)
    counting = ActorSpec(gym.spec(counted_id), LstmPolicy, {}, *spaces, n_steps=8)
    pool = RayActorPool(counting, 2, max_restarts=0, seed=0)
    arrived: dict[int, list] = {0: [], 1: []}

    def take() -> None:
        time.sleep(0.05)  # the actors step ahead: each has its next call's trajectories waiting too
        if (trajectory := pool.next(0.1)) is not None:
            arrived[trajectory.actor_id].append(trajectory)

    pool.start(LstmPolicy(env.observation_space, env.action_space, lambda _: 0).state_dict(), 0)
    try:
        wait_until(lambda: min(map(len, arrived.values())) >= 12, DEADLINE_S, f"too few: {arrived}", take)
    finally:
        pool.stop()
    for actor_id, trajectories in arrived.items():  # each env step once, in the order the env took them
        steps = [info[STEPS_KEY][1] for trajectory in trajectories for info in trajectory.infos]
        assert steps == list(range(1, len(steps) + 1)), (actor_id, steps)


def test_ray_actors_close_their_envs_when_they_fail_or_stop(ray_cluster, tmp_path):
    pool = RayActorPool(closing_spec(tmp_path, fail_at=12, once=str(tmp_path / "failed")), 2, 2, seed=0)
    pool.start(recall_policy().state_dict(), 1)
    try:
        wait_until(lambda: pool.restarts > 0, DEADLINE_S, "no Ray actor broke", lambda: pool.next(0.1))
        # a failed actor closes its env before it reports the failure
        assert len(closed_by(tmp_path)) >= pool.restarts, "a failed Ray actor left its env open"
        for actor_id in range(2):  # every actor has built its env before the pool stops
            next_from(pool, actor_id, incarnation=pool._incarnations[actor_id])
    finally:
        pool.stop()
    closes = closed_by(tmp_path)
    assert len(set(closes)) == len(closes) == 2 + pool.restarts, "each Ray actor closes its env once"


def test_a_vec_env_of_several_envs_becomes_that_many_actors(tmp_path):
    from stable_baselines3.common.env_util import make_vec_env

    model = make_ald(env=make_vec_env("IMaze-9-v0", n_envs=3), n_envs=2)
    assert model.n_actors == 3 and model.get_env().num_envs == 1
    model.save(tmp_path / "ald")
    loaded = ALD.load(tmp_path / "ald", env=make_vec_env("IMaze-9-v0", n_envs=4))
    loaded.learn(200)
    assert loaded.n_actors == 4 and loaded.get_env().num_envs == 1
    loaded.set_env(make_vec_env("IMaze-9-v0", n_envs=2))
    assert loaded.n_actors == 2 and loaded.get_env().num_envs == 1
    assert children() == []


def test_actors_that_cannot_start_leave_no_thread_running(monkeypatch):
    def refuse(self, params, version):
        raise RuntimeError("no actors today")

    monkeypatch.setattr(ProcessActorPool, "start", refuse)
    model = make_ald()
    with pytest.raises(RuntimeError, match="no actors today"):
        model.learn(1000)
    assert worker_threads() == [] and children() == []
