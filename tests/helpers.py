"""Test helpers: a minimal memory task (registered, for actor processes), an env that breaks, an env
with an action space the algorithms refuse, an interrupting callback, an env of any spaces; what
actor-pool tests run in other processes."""

import importlib.util
import os
import sys
import threading
import time
from pathlib import Path
from types import ModuleType

import gymnasium as gym
import numpy as np
import yaml
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv


class RecallEnv(gym.Env):
    """Step 0 shows one of two cues; `delay` blank steps follow; then a query step asks which cue it was.

    Observation (4,): cue A, cue B, query flag, blank flag. Actions: 0 or 1; only the answer at the
    query step counts (reward 1 if it names the cue, and the episode ends). A memoryless policy
    succeeds half the time.
    """

    def __init__(self, delay: int = 5) -> None:
        self.delay = delay
        self.observation_space = spaces.Box(0.0, 1.0, (4,), np.float32)
        self.action_space = spaces.Discrete(2)
        self._cue = self._t = 0

    def _obs(self) -> np.ndarray:
        obs = np.zeros(4, np.float32)
        if self._t == 0:
            obs[self._cue] = 1.0
        elif self._t > self.delay:
            obs[2] = 1.0
        else:
            obs[3] = 1.0
        return obs

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._cue, self._t = int(self.np_random.integers(2)), 0
        return self._obs(), {}

    def step(self, action):
        if self._t > self.delay:
            success = int(action) == self._cue
            return self._obs(), float(success), True, False, {"is_success": success}
        self._t += 1
        return self._obs(), 0.0, False, False, {}


class FailingRecallEnv(RecallEnv):
    """RecallEnv that raises on its `fail_at`-th step: always, or only once in all processes when
    `once` names a file (created by the first failure)."""

    def __init__(self, delay: int = 5, fail_at: int = 10, once: str | None = None) -> None:
        super().__init__(delay)
        self.fail_at, self.once, self._steps = fail_at, once, 0

    def step(self, action):
        self._steps += 1
        if self._steps == self.fail_at and not (self.once and os.path.exists(self.once)):
            if self.once:
                open(self.once, "w").close()
            raise RuntimeError("FailingRecallEnv broke on purpose")
        return super().step(action)


class ClosingRecallEnv(FailingRecallEnv):
    """FailingRecallEnv that appends its process id to the file `closed` when it is closed; with the
    default `fail_at=0` it never fails (steps count from 1)."""

    def __init__(self, closed: str, delay: int = 5, fail_at: int = 0, once: str | None = None) -> None:
        super().__init__(delay, fail_at, once)
        self.closed = closed

    def close(self) -> None:
        with open(self.closed, "a") as file:
            file.write(f"{os.getpid()}\n")
        super().close()


# Actor processes make their envs from a spec, so the test envs are registered.
RECALL_ID, FAILING_ID = "sb3-ald-tests/Recall-v0", "sb3-ald-tests/FailingRecall-v0"
CLOSING_ID = "sb3-ald-tests/ClosingRecall-v0"
for _id, _entry in ((RECALL_ID, RecallEnv), (FAILING_ID, FailingRecallEnv), (CLOSING_ID, ClosingRecallEnv)):
    if _id not in gym.registry:
        gym.register(_id, entry_point=_entry)


class ShiftReward(gym.RewardWrapper, gym.utils.RecordConstructorArgs):
    """Adds `shift` to every reward: a wrapper gym.make can remake from the env's spec."""

    def __init__(self, env: gym.Env, shift: float = 1.0) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, shift=shift)
        gym.RewardWrapper.__init__(self, env)
        self.shift = shift

    def reward(self, reward: float) -> float:
        return reward + self.shift


class TupleActions(gym.Wrapper):
    """The wrapped env with a Tuple action space, which the algorithms must refuse."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.action_space = spaces.Tuple([spaces.Discrete(2), spaces.Discrete(3)])


def small_budget_recall_model(cls, preset: Path, seed: int = 0, **overrides):
    """`cls` (VMPO or ALD) built from the `default:` entry of an experiment file, the small-budget settings,
    on RecallEnv with a delay of 5, the learner inline (one result per seed)."""
    entry = yaml.safe_load(preset.read_text())["default"]
    kwargs = {k: v for k, v in entry.items() if k not in ("n_envs", "n_timesteps")}
    env = make_vec_env(
        RecallEnv, n_envs=entry["n_envs"], seed=seed, vec_env_cls=DummyVecEnv, env_kwargs={"delay": 5}
    )
    return cls(env=env, seed=seed, async_learner=False, **{**kwargs, **overrides})


class StopAtSuccess(BaseCallback):
    """Stops once the success rate over the last 100 episodes reaches `threshold`."""

    def __init__(self, threshold: float) -> None:
        super().__init__()
        self.threshold = threshold
        self.success = 0.0

    def _on_step(self) -> bool:
        buffer = self.model.ep_success_buffer
        if len(buffer) == buffer.maxlen:
            self.success = float(np.mean(buffer))
        return self.success < self.threshold


class Interrupt(BaseCallback):
    """Raises KeyboardInterrupt (as Ctrl-C would) once `after` env steps have passed."""

    def __init__(self, after: int) -> None:
        super().__init__()
        self.after = after

    def _on_step(self) -> bool:
        if self.num_timesteps > self.after:
            raise KeyboardInterrupt
        return True


def children() -> list:
    """Child processes still alive (actor processes, env subprocesses)."""
    import multiprocessing

    return multiprocessing.active_children()


def worker_threads() -> list[threading.Thread]:
    """The threads sb3-ald starts (learner, distill workers) that are still alive."""
    return [t for t in threading.enumerate() if t.name.startswith("sb3-ald-")]


# How long a wait on another process may take before the test fails: generous, because a loaded CI
# machine can take minutes to start a process that imports torch (a passing test never waits it out).
DEADLINE_S = 300


def wait_until(condition, timeout: float, message: str, poll=lambda: time.sleep(0.05)) -> None:
    """Call `poll` until `condition()` holds; fail with `message` after `timeout` seconds (a deadline
    generous enough for a busy machine, never a measurement)."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"{message} (waited {timeout} s)")
        poll()


def alive(pid: int) -> bool:
    """Whether a process runs (a zombie has ended); Linux's /proc, which tests of processes need."""
    try:
        with open(f"/proc/{pid}/stat") as file:
            return file.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):  # gone before the open, or between open and read
        return False


def run_a_pool_until_killed(n_actors: int) -> None:
    """A main process for a kill -9 test: start a pool, print its actors' ids once each has sent a
    trajectory, then wait to be killed."""
    from sb3_ald.actor import ActorSpec
    from sb3_ald.actor_pool import ProcessActorPool
    from sb3_ald.policies import LstmPolicy

    env = gym.make(RECALL_ID)
    spec = ActorSpec(gym.spec(RECALL_ID), LstmPolicy, {}, env.observation_space, env.action_space, 8)
    pool = ProcessActorPool(spec, n_actors, max_restarts=0, seed=0)
    pool.start(LstmPolicy(env.observation_space, env.action_space, lambda _: 0).state_dict(), version=1)
    sent: set[int] = set()
    while len(sent) < n_actors:
        if (trajectory := pool.next(0.1)) is not None:
            sent.add(trajectory.actor_id)
    print(*pool.pids, flush=True)
    time.sleep(600)


class VersionCheck:
    """Stands in for an ActorLoop reading SharedParameters: counts loads, and torn ones (a tensor
    not wholly filled with the version read)."""

    def __init__(self) -> None:
        self.version, self.loads, self.torn = -1, 0, 0

    def load(self, state_dict, version: int) -> None:
        self.loads += 1
        self.torn += any(bool((tensor != version).any()) for tensor in state_dict.values())
        self.version = version


def read_parameters(params, lock, stop, counts) -> None:
    """A reader process: load whatever SharedParameters holds until `stop` is set; loads and torn
    loads go to the shared array `counts`."""
    reader = VersionCheck()
    while not stop.is_set():
        params.read_into(reader, lock)
        counts[0], counts[1] = reader.loads, reader.torn


def hold_lock(lock, held) -> None:
    """A reader process that takes its lock and keeps it until it is killed."""
    lock.acquire()
    held.set()
    time.sleep(600)


OBSERVATION_KINDS = (
    "box",
    "image",
    "image-channel-first",
    "discrete",
    "multidiscrete",
    "multibinary",
    "dict",
)
ACTION_KINDS = ("discrete", "multidiscrete", "multibinary", "box")


def observation_space(kind: str) -> spaces.Space:
    if kind == "box":
        return spaces.Box(-1.0, 1.0, (3,), np.float32)
    if kind == "image":  # channel-last uint8, as MiniGrid's ImgObsWrapper gives: SB3 transposes it
        return spaces.Box(0, 255, (7, 7, 3), np.uint8)
    if kind == "image-channel-first":
        return spaces.Box(0, 255, (3, 7, 7), np.uint8)
    if kind == "discrete":
        return spaces.Discrete(5)
    if kind == "multidiscrete":
        return spaces.MultiDiscrete([3, 4])
    if kind == "multibinary":
        return spaces.MultiBinary(4)
    if kind == "dict":
        # CombinedExtractor runs NatureCNN on images, which needs 36 x 36 at least
        image = spaces.Box(0, 255, (36, 36, 3), np.uint8)
        return spaces.Dict({"image": image, "cue": spaces.Discrete(2), "vec": observation_space("box")})
    raise ValueError(kind)


def action_space(kind: str) -> spaces.Space:
    return {
        "discrete": spaces.Discrete(3),
        "multidiscrete": spaces.MultiDiscrete([2, 3]),
        "multibinary": spaces.MultiBinary(3),
        "box": spaces.Box(-1.0, 1.0, (2,), np.float32),
    }[kind]


class SpacesEnv(gym.Env):
    """Any observation and action space SB3 takes, with a reward that depends on the action: random
    observations from the space, episodes of `length` steps ending in a time limit (so the final
    observation bootstraps), reward 1 minus the distance of the action to the space's first element."""

    def __init__(self, obs: str = "box", act: str = "discrete", length: int = 6) -> None:
        self.observation_space, self.action_space = observation_space(obs), action_space(act)
        self.length, self._t = length, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.observation_space.seed(int(self.np_random.integers(2**31)))
        self._t = 0
        return self.observation_space.sample(), {}

    def step(self, action):
        assert self.action_space.contains(np.asarray(action, self.action_space.dtype)), action
        self._t += 1
        distance = float(np.abs(np.asarray(action, np.float64) - self._best()).mean())
        truncated = self._t >= self.length
        return self.observation_space.sample(), 1.0 - distance, False, truncated, {}

    def _best(self) -> np.ndarray:
        space = self.action_space
        return np.asarray(space.low if isinstance(space, spaces.Box) else 0, np.float64)


SPACES_ID = "sb3-ald-tests/Spaces-v0"
if SPACES_ID not in gym.registry:
    gym.register(SPACES_ID, entry_point=SpacesEnv)


def load_experiment(name: str) -> ModuleType:
    """``experiments/<name>.py`` as a module: the scripts are not a package. Their folder goes on the path, as
    ``python experiments/<name>.py`` puts it there, so a script's import of another resolves."""
    folder = Path(__file__).resolve().parents[1] / "experiments"
    if str(folder) not in sys.path:
        sys.path.append(str(folder))
    path = folder / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def rollouts(model, n: int = 1) -> list:
    """The model's next `n` rollouts, collected as learn() collects them but not trained on (SB3's set-up
    of a learn() without the learning)."""
    _, callback = model._setup_learn(10_000, None, True, "run", False)
    return [model.collect_rollouts(model.env, callback, model.n_steps) for _ in range(n)]
