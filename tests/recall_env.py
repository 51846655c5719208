"""A minimal memory task for fast learning tests: recall a cue after a delay."""

import gymnasium as gym
import numpy as np
from gymnasium import spaces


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
