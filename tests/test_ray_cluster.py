"""ALD's actors across the nodes of a Ray cluster: Ray's own multi-node harness on this machine's loopback
(:class:`sb3_ald.bench.cluster.LocalCluster`). The head holds the driver and the learner and no CPU for
actors; two nodes of 2 CPUs hold the actors, the second with a ``labelled`` resource."""

from collections import Counter
from pathlib import Path

import gymnasium as gym
import pandas
import pytest
from helpers import DEADLINE_S, wait_until
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import configure

from sb3_ald import ALD, LstmPolicy
from sb3_ald.actor import ActorSpec
from sb3_ald.actor_pool import ActorPoolError
from sb3_ald.bench.cluster import LOOPBACK, LocalCluster  # before Ray is imported: it sets the loopback
from sb3_ald.bench.step_count import LostSteps, register_counted
from sb3_ald.ray_pool import TRAJECTORIES_PER_CALL, RayActorPool

SMALL_GTRXL = {"d_model": 32, "n_layers": 1, "n_heads": 2, "head_dim": 16, "mem_len": 16}


class Nodes(LocalCluster):
    def ensure_two(self) -> None:
        """Two actor nodes, the second labelled, whatever an earlier test removed."""
        if not self.actor_nodes:
            self.add()
        if len(self.actor_nodes) == 1:
            self.add(labelled=10)


@pytest.fixture(scope="module")
def nodes():
    ray = pytest.importorskip("ray")
    tests = str(Path(__file__).resolve().parent)
    with Nodes(nodes=1, runtime_env={"env_vars": {"PYTHONPATH": tests}}) as cluster:
        cluster.ensure_two()
        assert {node["NodeManagerAddress"] for node in ray.nodes()} == {LOOPBACK}
        yield cluster


def make_ald(**kwargs) -> ALD:
    settings = {"n_envs": 4, "n_steps": 20, "batch_size": 4, "seed": 0, "n_distill_workers": 1}
    return ALD(
        "LstmPolicy", "IMaze-9-v0", actors="ray", learner_policy_kwargs=SMALL_GTRXL, **{**settings, **kwargs}
    )


class During(BaseCallback):
    """Calls ``action(model)`` once, after ``after`` env steps of ``learn()``; and keeps the pool's count of
    restarts so far, which goes with the pool at the end of ``learn()``."""

    def __init__(self, after: int, action) -> None:
        super().__init__()
        self.after, self.action, self.result = after, action, None
        self.done = False
        self.restarts = 0

    def _on_step(self) -> bool:
        self.restarts = self.model.acting.pool.restarts
        if not self.done and self.num_timesteps >= self.after:
            self.done = True
            self.result = self.action(self.model)
        return True


def placement(model: ALD) -> dict[int, str]:
    return model.acting.pool.placement()


def learn_where_asked(total_timesteps: int) -> dict:
    """The docs' recipe for a learner on a node the user names: ``learn()`` in a Ray task that asks for that
    node's resource. Says where the learner ran and where its actors did."""
    import ray

    where = During(total_timesteps // 2, placement)
    model = make_ald()
    model.learn(total_timesteps, callback=where)
    return {"learner": ray.get_runtime_context().get_node_id(), "actors": where.result,
            "steps": model.num_timesteps}  # fmt: skip


def test_the_learner_goes_to_the_node_named_and_its_actors_spread_over_the_nodes_or_where_asked(nodes):
    import ray

    nodes.ensure_two()
    (labelled,) = [
        node["NodeID"] for node in ray.nodes() if node["Alive"] and "labelled" in node["Resources"]
    ]
    task = ray.remote(num_cpus=1, resources={"labelled": 1})(learn_where_asked)
    ran = ray.get(task.remote(100), timeout=DEADLINE_S)
    assert ran["learner"] == labelled and ran["steps"] >= 100, ran
    placed = list(ran["actors"].values())
    assert set(placed) == nodes.ids() and placed.count(placed[0]) == 2, ran  # two on each node
    asked = During(100, placement)
    labelled_only = make_ald(n_envs=3, batch_size=3, ray_actor_options={"resources": {"labelled": 0.1}})
    labelled_only.learn(150, callback=asked)  # more actors than the node has CPUs
    assert set(asked.result.values()) == {labelled}, asked.result


class Lags(BaseCallback):
    """The policy lag of every env step: versions sent to the actors minus those that acted at that step."""

    def __init__(self) -> None:
        super().__init__()
        self.lags: list[int] = []

    def _on_step(self) -> bool:
        self.lags.append(self.model.acting.version - self.locals["policy_version"])
        return True


def test_a_node_lost_mid_run_has_its_actors_replaced_on_the_nodes_left_and_learn_completes(nodes, tmp_path):
    nodes.ensure_two()

    def lose_a_node(model: ALD) -> tuple[dict[int, str], str]:
        where, node = placement(model), nodes.actor_nodes[0]
        nodes.remove(node)
        return where, node.node_id

    lost, after, lags = During(400, lose_a_node), During(1000, placement), Lags()
    model = make_ald(n_envs=2, batch_size=2)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(1200, callback=[lost, after, lags], log_interval=1)
    where, gone = lost.result
    assert model.num_timesteps >= 1200 and list(where.values()).count(gone) == 1, where  # one actor per node
    seen = f"placed {where}, lost {gone}, then {after.result}, {after.restarts} restart(s)"
    assert after.restarts == 1, f"the lost node's actor replaced once: {seen}"
    assert set(after.result.values()) == nodes.ids(), f"and on the node left: {seen}"
    # what the batches mixed, the lost actor's last calls and its replacement's included, is what the log says
    logged = pandas.read_csv(tmp_path / "progress.csv")["train/policy_lag_max"].dropna()
    assert min(lags.lags) >= 0 and max(lags.lags) == logged.max(), (lags.lags, logged.tolist())


def test_an_actor_lost_with_its_node_loses_fewer_env_steps_than_one_trajectory(nodes, tmp_path):
    nodes.ensure_two()
    counted_id = register_counted("IMaze-9-v0", str(tmp_path))  # each env keeps the steps it took
    env = gym.make(counted_id)
    n_steps = 8
    spec = ActorSpec(gym.spec(counted_id), LstmPolicy, {}, env.observation_space, env.action_space, n_steps)
    pool = RayActorPool(spec, 2, max_restarts=1, seed=0)
    delivered: Counter = Counter()  # trajectories by (actor, incarnation)
    counted, losses = LostSteps(), {}

    def take() -> None:
        if (trajectory := pool.next(0.1)) is not None:
            delivered[trajectory.actor_id, trajectory.incarnation] += 1
            for info in trajectory.infos:
                if (lost := counted.see(trajectory.actor_id, info)) is not None:
                    losses[trajectory.actor_id] = lost

    pool.start(LstmPolicy(env.observation_space, env.action_space, lambda _: 0).state_dict(), 0)
    try:
        # several calls of each actor's done, and its next under way
        started = lambda: all(delivered[i, 0] > TRAJECTORIES_PER_CALL for i in range(2))  # noqa: E731
        wait_until(started, DEADLINE_S, f"the actors did not start: {delivered}", take)
        (lost,) = [i for i, node in pool.placement().items() if node == nodes.actor_nodes[0].node_id]
        nodes.remove(nodes.actor_nodes[0])
        replaced = lambda: delivered[lost, 1] > 0  # noqa: E731
        wait_until(replaced, DEADLINE_S, f"the lost actor {lost} was not replaced: {delivered}", take)
    finally:
        pool.stop()
    assert list(losses) == [lost], losses  # its replacement's first step tells what it lost
    assert 0 <= losses[lost] < n_steps, f"actor {lost} sent {delivered[lost, 0]} of {n_steps}, lost {losses}"
    assert pool.restarts == 1


def test_with_no_node_left_for_actors_learn_stops_with_a_clear_error(nodes):
    nodes.ensure_two()

    def lose_every_node(model: ALD) -> None:
        for node in list(nodes.actor_nodes):
            nodes.remove(node)

    model = make_ald(n_envs=2, batch_size=2)
    with pytest.raises(ActorPoolError, match="no live node of the Ray cluster can host an actor"):
        model.learn(100_000, callback=During(200, lose_every_node))


DRIVER = """
import sys
import ray
from stable_baselines3.common.callbacks import CheckpointCallback
from sb3_ald import ALD, LstmPolicy

ray.init(address=sys.argv[1], log_to_driver=False)
model = ALD("LstmPolicy", "IMaze-9-v0", actors="ray", n_envs=2, n_steps=20, batch_size=2, seed=0,
            learner_policy_kwargs={small})
model.learn(10**9, callback=CheckpointCallback(200, sys.argv[2], save_replay_buffer=True))
"""


@pytest.mark.slow  # a second driver process and two pools' start-up (about 40 s)
def test_a_lost_driver_resumes_from_its_last_checkpoint_with_the_docs_recipe(nodes, tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    from sb3_ald.bench.cluster import LocalCluster

    nodes.ensure_two()
    script = DRIVER.replace("{small}", repr(SMALL_GTRXL))
    cluster: LocalCluster = nodes
    driver = subprocess.Popen([sys.executable, "-c", script, cluster.cluster.address, str(tmp_path)])
    try:
        deadline = time.monotonic() + 240
        while len(replays := list(tmp_path.glob("rl_model_replay_buffer_*_steps.pkl"))) < 2:
            assert driver.poll() is None, f"the driver exited with {driver.returncode}"
            assert time.monotonic() < deadline, "no two checkpoints within 240 s"
            time.sleep(0.5)
    finally:
        os.kill(driver.pid, signal.SIGKILL)  # the driver's machine lost
        driver.wait(timeout=60)
    steps = sorted(int(path.name.split("_")[-2]) for path in replays)[-2]  # the last may be half written
    model = ALD.load(tmp_path / f"rl_model_{steps}_steps.zip", env=gym.make("IMaze-9-v0"), force_reset=False)
    model.load_replay_buffer(tmp_path / f"rl_model_replay_buffer_{steps}_steps.pkl")
    assert model.num_timesteps == steps and len(model.replay_buffer) > 0
    model.learn(200, reset_num_timesteps=False)
    assert model.num_timesteps >= steps + 200
