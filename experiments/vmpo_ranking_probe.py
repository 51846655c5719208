"""Does V-MPO's top-half ranking lose the action signal when the value's error varies by state?

    PYTHONPATH=. python experiments/vmpo_ranking_probe.py --out experiments/results/probes/vmpo_ranking.jsonl

V-MPO ranks the advantages of a whole batch, across states, and fits the top half; PPO weights each
sample by its own advantage. Where the value's error differs from state to state by more than actions
change the return, the top half would be chosen by the states the value underrates. This probe puts
that to a test on a one-step contextual bandit: obs x ~ U(-1, 1), a Box action a, reward
-(a - x)^2 + k * sign(sin(f * pi * x)), i.e. a state-dependent offset the value has to learn (f = 4:
8 stripes, learnt fast; f = 40: 80 stripes, not learnt at this budget). VMPO and RecurrentPPO get the
same model (one LSTM of 64, a hidden layer of 64 per head) and the same updates (rollouts of 8 envs x
20 steps, 10 gradient steps on each, lr 1e-3), 20k env steps, 3 seeds. The score is the action part
alone, -(a - x)^2 of the deterministic policy on 500 fixed states (a random policy: about -0.33).
"""

from __future__ import annotations

import argparse
import json
import time
from datetime import date

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv


class OffsetBandit(gym.Env):
    """One step: reward -(a - x)^2 + k * sign(sin(f pi x)) for the observed x."""

    def __init__(self, k: float, f: float) -> None:
        self.k, self.f = k, f
        self.observation_space = spaces.Box(-1, 1, (1,), np.float32)
        self.action_space = spaces.Box(-2, 2, (1,), np.float32)

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.x = float(self.np_random.uniform(-1, 1))
        return np.array([self.x], np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        a = float(np.clip(action[0], -2, 2))
        reward = -((a - self.x) ** 2) + self.k * float(np.sign(np.sin(self.f * np.pi * self.x)))
        return np.array([self.x], np.float32), reward, True, False, {}


def score(model, n: int = 500) -> float:
    xs = np.random.default_rng(123).uniform(-1, 1, n).astype(np.float32)
    actions, _ = model.predict(xs[:, None], None, np.ones(n, bool), deterministic=True)
    return float(-np.mean((np.clip(actions[:, 0], -2, 2) - xs) ** 2))


def run(algo: str, k: float, f: float, seed: int, steps: int) -> dict:
    env = make_vec_env(lambda: OffsetBandit(k, f), n_envs=8, seed=seed, vec_env_cls=DummyVecEnv)
    if algo == "vmpo":
        from sb3_ald import VMPO

        model = VMPO(
            "LstmPolicy", env, n_steps=20, batch_size=8, n_epochs=10, learning_rate=1e-3,
            dual_learning_rate=1e-2, vtrace_lambda=0.8, gamma=0.9, seed=seed, async_learner=False,
            policy_kwargs={"lstm_hidden_size": 64, "net_arch": [64]},
        )  # fmt: skip
    else:
        from sb3_contrib import RecurrentPPO

        model = RecurrentPPO(
            "MlpLstmPolicy", env, n_steps=20, batch_size=160, n_epochs=10, learning_rate=1e-3, gamma=0.9,
            gae_lambda=0.8, seed=seed,
            policy_kwargs={"lstm_hidden_size": 64, "shared_lstm": True, "enable_critic_lstm": False,
                           "net_arch": [64], "ortho_init": False},
        )  # fmt: skip
    began = time.perf_counter()
    model.learn(steps)
    seconds = time.perf_counter() - began
    return {"algo": algo, "k": k, "f": f, "seed": seed, "steps": steps, "score": round(score(model), 4),
            "seconds": round(seconds, 1), "date": date.today().isoformat()}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--cases", default="0:4,3:4,3:40", help="k:f pairs, comma separated")
    parser.add_argument("--out", default=None, help="append one JSON line per run here")
    args = parser.parse_args()
    th.set_num_threads(1)
    for case in args.cases.split(","):
        k, f = (float(x) for x in case.split(":"))
        for algo in ("vmpo", "ppo"):
            for seed in range(args.seeds):
                line = json.dumps(run(algo, k, f, seed, args.steps))
                print(line, flush=True)
                if args.out:
                    with open(args.out, "a") as file:
                        file.write(line + "\n")


if __name__ == "__main__":
    main()
