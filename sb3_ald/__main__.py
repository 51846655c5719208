"""`python -m sb3_ald`: the README's main job. ALD learns IMaze-9 on this machine and says how it went.

With no arguments it trains ALD with the CPU preset (``sb3_ald/presets/ald_cpu.yml``: 32 in-process
envs, an LSTM-32 actor, a GTrXL learner of d 64) on IMaze-9-v0, with a progress bar that shows the
success rate over the last 100 episodes, until that rate reaches 0.9 (or ``--max-steps``). Then it
saves the model, exports the distilled actor for numpy (``sb3_ald.runtime.NumpyActor``, no torch),
runs that actor on 100 new episodes, and ends with a verdict: env steps and seconds to 0.9, the
deployed actor's success rate, the committed figures to compare with, and where everything went.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback, ProgressBarCallback

from sb3_ald.actor_pool import ACTOR_KINDS
from sb3_ald.ald import ALD
from sb3_ald.export import write_actor
from sb3_ald.paper_envs import ENV_IDS
from sb3_ald.preset import PRESET_KINDS, load_preset
from sb3_ald.runtime import NumpyActor

#: The committed figures the verdict compares with: ALD, CPU preset, batched acting (32 in-process
#: envs), median over 3 seeds of experiments/results/IMaze-9-v0/summary.json (Intel Xeon, 2 cores).
REFERENCE = {"IMaze-9-v0": {"steps": 403_200, "seconds": 38.5, "source": "experiments/results/IMaze-9-v0"}}


class SuccessProgressBar(ProgressBarCallback):
    """SB3's progress bar, with the success rate over the last episodes next to it."""

    def _on_step(self) -> bool:
        super()._on_step()
        successes = self.model.ep_success_buffer
        if self.n_calls % 20 == 0 and successes:
            self.pbar.set_description(f"success {np.mean(successes):.2f}", refresh=False)
        return True


class StopAtSuccess(BaseCallback):
    """Stops training once the success rate over the last `window` episodes reaches `target`."""

    def __init__(self, target: float, window: int = 100) -> None:
        super().__init__()
        self.target, self.window = target, window
        self.reached_at: tuple[int, float] | None = None  # (env steps, seconds)
        self._began = 0.0

    def _on_training_start(self) -> None:
        self._began = time.perf_counter()

    def _on_step(self) -> bool:
        successes = self.model.ep_success_buffer
        if len(successes) >= self.window and np.mean(successes) >= self.target:
            self.reached_at = (self.num_timesteps, time.perf_counter() - self._began)
            return False
        return True


def deployed_success(actor_path: Path, env_id: str, episodes: int, seed: int) -> float:
    """Success rate of the exported actor (numpy alone), sampling its actions, on new episodes."""
    actor, env = NumpyActor(actor_path, seed=seed), gym.make(env_id)
    successes = []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        state, start, done, info = None, np.ones(1), False, {}
        while not done:
            action, state = actor.step(obs, state, start)
            obs, _, terminated, truncated, info = env.step(action.item())
            start, done = np.zeros(1), terminated or truncated
        successes.append(bool(info.get("is_success", False)))
    env.close()
    return float(np.mean(successes))


def verdict(
    env_id: str, target: float, stop: StopAtSuccess, model: ALD, deployed: float, episodes: int
) -> str:
    reference = REFERENCE.get(env_id)
    if stop.reached_at is not None:
        steps, seconds = stop.reached_at
        line = f"ALD reached {target:.2f} success on {env_id} after {steps:,} env steps in {seconds:.0f} s"
    else:
        rate = np.mean(model.ep_success_buffer) if model.ep_success_buffer else 0.0
        line = (
            f"ALD did NOT reach {target:.2f} success on {env_id} within {model.num_timesteps:,} env steps "
            f"(last {len(model.ep_success_buffer)} episodes: {rate:.2f})"
        )
    if reference is not None:
        line += (
            f"; the committed figure is {reference['steps'] / 1e6:.2f}M env steps and "
            f"{reference['seconds']:.0f} s (median of 3 seeds, 2 cores, {reference['source']})"
        )
    deployed_line = (
        f"The deployed actor (numpy, no torch) succeeded in {deployed:.0%} of {episodes} new episodes."
    )
    return f"{line}.\n{deployed_line}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--env", default="IMaze-9-v0", choices=ENV_IDS)
    parser.add_argument("--preset", default="cpu", choices=PRESET_KINDS, help="sb3_ald/presets/ald[_cpu].yml")
    parser.add_argument(
        "--target", type=float, default=0.9, help="success rate (last 100 episodes) to stop at"
    )
    parser.add_argument(
        "--max-steps", type=int, default=None, help="env steps at most (default: the preset's)"
    )
    parser.add_argument(
        "--out", type=Path, default=Path("ald_run"), help="folder for the log, model and actor"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--actors", choices=ACTOR_KINDS, default="vecenv", help="who steps the envs")
    parser.add_argument(
        "--n-envs", type=int, default=None, help="envs, or actors with a pool (default: preset's)"
    )
    parser.add_argument("--eval-episodes", type=int, default=100, help="episodes the deployed actor plays")
    args = parser.parse_args(argv)

    th.set_num_threads(1)  # as the committed figures ran: on few cores torch's threads contend with ALD's
    overrides = {"n_envs": args.n_envs} if args.n_envs is not None else {}
    max_steps = args.max_steps or int(load_preset("ald", args.preset, args.env)["n_timesteps"])
    model = ALD.from_preset(
        args.preset,
        args.env,
        actors=args.actors,
        seed=args.seed,
        tensorboard_log=str(args.out / "tensorboard"),
        **overrides,
    )
    print(
        f"ALD, {args.preset} preset, on {args.env}: until {args.target:.2f} success "
        f"({max_steps:,} env steps at most)"
    )
    stop, bar = StopAtSuccess(args.target), SuccessProgressBar()
    try:
        model.learn(max_steps, callback=[bar, stop], tb_log_name="ALD")
        checkpoint = args.out / f"ald_{args.env}.zip"
        model.save(checkpoint)
        actor = write_actor(model.policy, args.out / "actor", "numpy")
    except KeyboardInterrupt:
        if getattr(bar, "pbar", None) is not None:
            bar.pbar.close()  # else tqdm's finaliser complains while the interpreter shuts down
        print(f"\ninterrupted after {model.num_timesteps:,} env steps; nothing saved", file=sys.stderr)
        return 130
    finally:
        model.close()
    deployed = deployed_success(actor, args.env, args.eval_episodes, args.seed + 10_000)
    print(verdict(args.env, args.target, stop, model, deployed, args.eval_episodes))
    print(f"TensorBoard log: {args.out / 'tensorboard'}  (tensorboard --logdir {args.out / 'tensorboard'})")
    print(f"model: {checkpoint}  (ALD.load)")
    print(f"deployable actor: {actor}  (sb3_ald.runtime.NumpyActor; python -m sb3_ald.export for onnx)")
    return 0 if stop.reached_at is not None else 1


if __name__ == "__main__":
    sys.exit(main())
