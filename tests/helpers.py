"""Test helpers: a minimal memory task, an env with continuous actions, an interrupting callback."""

import threading

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback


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


class BoxActions(gym.Wrapper):
    """The wrapped env with a continuous action space, which the algorithms must refuse."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.action_space = spaces.Box(-1, 1, (2,))


class Interrupt(BaseCallback):
    """Raises KeyboardInterrupt (as Ctrl-C would) once `after` env steps have passed."""

    def __init__(self, after: int) -> None:
        super().__init__()
        self.after = after

    def _on_step(self) -> bool:
        if self.num_timesteps > self.after:
            raise KeyboardInterrupt
        return True


def worker_threads() -> list[threading.Thread]:
    """The threads sb3-ald starts (learner, distill workers) that are still alive."""
    return [t for t in threading.enumerate() if t.name.startswith("sb3-ald-")]
