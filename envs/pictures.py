"""`python -m envs.pictures`: draw each environment's first frame for the README (needs `[plots]`)."""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import matplotlib.pyplot as plt

from . import ENV_IDS


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m envs.pictures", description=__doc__)
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "images")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for env_id in ENV_IDS:
        env = gym.make(env_id, render_mode="rgb_array")
        env.reset(seed=args.seed)
        path = args.out / f"{env_id}.png"
        plt.imsave(path, env.render())
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
