"""`python -m envs --env IMaze-9-v0`: run a random policy and print what it scores (a smoke run)."""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

from . import ENV_IDS


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m envs", description=__doc__)
    parser.add_argument("--env", default="IMaze-9-v0", choices=ENV_IDS)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--render", action="store_true", help="print the first episode's last frame")
    args = parser.parse_args(argv)

    env = gym.make(args.env, render_mode="ansi" if args.render else None)
    env.action_space.seed(args.seed)
    returns, successes, steps = [], [], 0
    start = time.perf_counter()
    for episode in range(args.episodes):
        env.reset(seed=args.seed + episode)
        done, ret = False, 0.0
        while not done:
            _, reward, terminated, truncated, info = env.step(env.action_space.sample())
            ret += float(reward)
            steps += 1
            done = terminated or truncated
        if args.render and episode == 0:
            print(env.render())
        returns.append(ret)
        successes.append(info["is_success"])
    elapsed = time.perf_counter() - start
    print(
        f"{args.env}: random policy, {args.episodes} episodes, {steps} steps, "
        f"mean return {np.mean(returns):.3f}, success rate {np.mean(successes):.3f}, "
        f"{steps / elapsed:,.0f} steps/s (through gym.make's wrappers)"
    )
    env.close()


if __name__ == "__main__":
    main()
