"""`python -m sb3_ald`: train ALD with its defaults on an env, then evaluate and save the actor.

The main job of the README: a short ALD run (``--steps``) shows the whole system working; the
saved zip is what ``ALD.load`` reads, and its actor is the model to deploy.
"""

from __future__ import annotations

import argparse

from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from envs import ENV_IDS
from sb3_ald.actor_pool import ACTOR_KINDS
from sb3_ald.ald import ALD


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--env", default="IMaze-9-v0", choices=ENV_IDS)
    parser.add_argument("--steps", type=int, default=50_000, help="env steps to train for")
    parser.add_argument("--save", default="ald_model", help="where to save the model (an SB3 zip)")
    parser.add_argument("--tensorboard-log", default=None)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--actors", choices=ACTOR_KINDS, default="vecenv", help="who steps the envs")
    parser.add_argument("--n-envs", type=int, default=30, help="envs, or actors with an actor pool")
    args = parser.parse_args(argv)

    model = ALD(
        "LstmPolicy",
        args.env,
        n_envs=args.n_envs,
        actors=args.actors,
        tensorboard_log=args.tensorboard_log,
        seed=args.seed,
        verbose=1,
    )
    try:
        model.learn(args.steps, progress_bar=True)
        model.save(args.save)
        eval_env = make_vec_env(args.env, n_envs=4, seed=args.seed + 1)
        mean, std = evaluate_policy(model, eval_env, n_eval_episodes=20)
        print(f"{args.env}: {model.num_timesteps} env steps, actor return {mean:.3f} +/- {std:.3f}")
        print(f"saved {args.save}.zip; ALD.load('{args.save}') gives the actor back for predict()")
    finally:
        model.close()


if __name__ == "__main__":
    main()
