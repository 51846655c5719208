"""`python -m sb3_ald`: the README's main job. ALD learns IMaze-9 on this machine and says how it went.

With no arguments it trains ALD with the CPU preset (``sb3_ald/presets/ald_cpu.yml``: 32 in-process
envs, an LSTM-32 actor, a GTrXL learner of d 64) on IMaze-9-v0, with a progress bar that shows the
success rate over the last 100 episodes, until that rate reaches 0.9 (or ``--max-steps``). Then it
saves the model, exports the distilled actor for numpy (``sb3_ald.runtime.NumpyActor``, no torch),
runs that actor on 100 new episodes, and ends with a verdict: env steps and seconds to 0.9, the
deployed actor's success rate, the committed figures to compare with, and where everything went.

``--env`` takes any registered env id (rl-zoo3's, popgym's and MiniGrid's too, when installed); an env
without an entry in the preset gets its ``default:`` entry. An env that reports no ``is_success``
(CartPole-v1, say) trains for the whole budget, and the verdict gives mean episode returns instead.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback, ProgressBarCallback

from sb3_ald.actor_pool import ACTOR_KINDS
from sb3_ald.ald import ALD
from sb3_ald.export import write_actor
from sb3_ald.paper_envs import ENV_IDS
from sb3_ald.preset import PRESET_KINDS, load_preset, wrapper_class
from sb3_ald.registry import register_envs
from sb3_ald.runtime import NumpyActor

#: The committed figures the verdict compares with: ALD, CPU preset, batched acting (32 in-process
#: envs), median over 3 seeds of experiments/results/IMaze-9-v0/summary.json (Intel Xeon, 2 cores).
REFERENCE = {"IMaze-9-v0": {"steps": 403_200, "seconds": 38.5, "source": "experiments/results/IMaze-9-v0"}}


def mean_return(model: ALD) -> float | None:
    """Mean return of the last episodes (SB3's window of 100), None before any episode has ended."""
    episodes = model.ep_info_buffer
    return float(np.mean([episode["r"] for episode in episodes])) if episodes else None


class EpisodeProgressBar(ProgressBarCallback):
    """SB3's progress bar, with the success rate over the last episodes next to it, or their mean return
    while the env reports no success."""

    def _on_step(self) -> bool:
        super()._on_step()
        if self.n_calls % 20 == 0:
            successes, returns = self.model.ep_success_buffer, mean_return(self.model)
            if successes:
                self.pbar.set_description(f"success {np.mean(successes):.2f}", refresh=False)
            elif returns is not None:
                self.pbar.set_description(f"return {returns:.1f}", refresh=False)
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


@dataclass(frozen=True)
class Deployed:
    """What the exported actor did on new episodes; ``success`` is None for an env that reports none."""

    success: float | None
    mean_return: float
    episodes: int


def env_action(space: gym.Space, action: np.ndarray) -> Any:
    """The runtime's action as `space` takes it: an int for Discrete, else an array of the space's shape."""
    if isinstance(space, gym.spaces.Discrete):
        return int(action)
    return np.asarray(action).reshape(space.shape)


def eval_env(env_id: str, hyperparams: dict[str, Any]) -> gym.Env:
    """A new env as training had it: the preset entry's ``env_wrapper`` around ``gym.make``."""
    wrapper, env = wrapper_class(hyperparams), gym.make(env_id)
    return wrapper(env) if wrapper is not None else env


def deployed_episodes(actor_path: Path, env: gym.Env, episodes: int, seed: int) -> Deployed:
    """Success rate and mean return of the exported actor (numpy alone), sampling its actions, on new
    episodes of `env` (closed after); the actor normalises raw observations itself where training did."""
    actor = NumpyActor(actor_path, seed=seed)
    successes, returns, reported = [], [], False
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        state, start, done, info, total = None, np.ones(1), False, {}, 0.0
        while not done:
            action, state = actor.step(obs, state, start)
            obs, reward, terminated, truncated, info = env.step(env_action(env.action_space, action))
            start, done, total = np.zeros(1), terminated or truncated, total + float(reward)
        returns.append(total)
        reported = reported or "is_success" in info
        successes.append(bool(info.get("is_success", False)))
    env.close()
    return Deployed(float(np.mean(successes)) if reported else None, float(np.mean(returns)), episodes)


def reports_success(model: ALD, deployed: Deployed) -> bool:
    """Whether the env says ``is_success`` at episode ends, in training or in the deployed episodes."""
    return bool(model.ep_success_buffer) or deployed.success is not None


def verdict(env_id: str, target: float, stop: StopAtSuccess, model: ALD, deployed: Deployed) -> str:
    """The job's last words: how far ALD got and what the deployed actor does."""
    if not reports_success(model, deployed):
        return return_verdict(env_id, model, deployed)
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
        f"The deployed actor (numpy, no torch) succeeded in {deployed.success or 0.0:.0%} of "
        f"{deployed.episodes} new episodes."
    )
    return f"{line}.\n{deployed_line}"


def return_verdict(env_id: str, model: ALD, deployed: Deployed) -> str:
    """The verdict for an env without ``is_success``: no target to reach, so mean returns."""
    training = mean_return(model)
    during = (
        f"mean return {training:.2f} over the last {len(model.ep_info_buffer)} episodes"
        if training is not None
        else "no episode ended during training"
    )
    return (
        f"{env_id} reports no success (no info['is_success']), so ALD trained for the whole budget: "
        f"{model.num_timesteps:,} env steps, {during}.\n"
        f"The deployed actor (numpy, no torch) scored a mean return of {deployed.mean_return:.2f} over "
        f"{deployed.episodes} new episodes."
    )


def positive_int(text: str) -> int:
    """argparse's type for budgets and counts: 0 or fewer would measure nothing."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m sb3_ald", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--env",
        default="IMaze-9-v0",
        help=f"a registered env id (default: %(default)s; the paper's are {', '.join(ENV_IDS)})",
    )
    parser.add_argument("--preset", default="cpu", choices=PRESET_KINDS, help="sb3_ald/presets/ald[_cpu].yml")
    parser.add_argument(
        "--target",
        type=float,
        default=0.9,
        help="success rate (last 100 episodes) to stop at, for an env that reports is_success",
    )
    parser.add_argument(
        "--max-steps", type=positive_int, default=None, help="env steps at most (default: the preset's)"
    )
    parser.add_argument(
        "--out", type=Path, default=Path("ald_run"), help="folder for the log, model and actor"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--actors", choices=ACTOR_KINDS, default="vecenv", help="who steps the envs")
    parser.add_argument(
        "--n-envs", type=positive_int, default=None, help="envs, or actors with a pool (default: preset's)"
    )
    parser.add_argument(
        "--eval-episodes", type=positive_int, default=100, help="episodes the deployed actor plays"
    )
    args = parser.parse_args(argv)
    try:
        register_envs(args.env)
    except ImportError as error:  # the extra that registers it is missing; the error names it
        parser.error(f"argument --env: {error}")
    except gym.error.Error as error:  # gymnasium's NameNotFound, VersionNotFound, ... with its suggestions
        parser.error(
            f"argument --env: {args.env!r}: {error} (--env takes a registered env id, e.g. IMaze-9-v0)"
        )

    th.set_num_threads(1)  # as the committed figures ran: on few cores torch's threads contend with ALD's
    overrides = {"n_envs": args.n_envs} if args.n_envs is not None else {}
    hyperparams = load_preset("ald", args.preset, args.env)
    max_steps = args.max_steps or int(hyperparams["n_timesteps"])
    try:
        model = ALD.from_preset(
            args.preset,
            args.env,
            actors=args.actors,
            seed=args.seed,
            tensorboard_log=str(args.out / "tensorboard"),
            **overrides,
        )
    except ValueError as error:  # a combination ALD refuses, e.g. a VecNormalize entry on actor processes
        parser.error(f"--env {args.env} --preset {args.preset} --actors {args.actors}: {error}")
    normalize = model.get_vec_normalize_env()
    print(
        f"ALD, {args.preset} preset, on {args.env}: until {args.target:.2f} success "
        f"({max_steps:,} env steps at most)"
    )
    stop, bar = StopAtSuccess(args.target), EpisodeProgressBar()
    checkpoint = args.out / f"ald_{args.env.replace('/', '-')}.zip"  # a namespaced id makes no folder
    statistics = checkpoint.with_suffix("") / "vecnormalize.pkl"  # where rl-zoo3 keeps it: export finds it
    try:
        model.learn(max_steps, callback=[bar, stop], tb_log_name="ALD")
        model.save(checkpoint)
        if normalize is not None:
            statistics.parent.mkdir(parents=True, exist_ok=True)
            normalize.save(str(statistics))
        actor = write_actor(model.policy, args.out / "actor", "numpy", vec_normalize=normalize)
    except KeyboardInterrupt:
        if getattr(bar, "pbar", None) is not None:
            bar.pbar.close()  # else tqdm's finaliser complains while the interpreter shuts down
        print(f"\ninterrupted after {model.num_timesteps:,} env steps; nothing saved", file=sys.stderr)
        return 130
    finally:
        model.close()
    env = eval_env(args.env, hyperparams)
    deployed = deployed_episodes(actor, env, args.eval_episodes, args.seed + 10_000)
    print(verdict(args.env, args.target, stop, model, deployed))
    print(f"TensorBoard log: {args.out / 'tensorboard'}  (tensorboard --logdir {args.out / 'tensorboard'})")
    print(f"model: {checkpoint}  (ALD.load)")
    if normalize is not None:
        print(f"observation statistics: {statistics}  (VecNormalize.load; the actor carries them)")
    print(f"deployable actor: {actor}  (sb3_ald.runtime.NumpyActor; python -m sb3_ald.export for onnx)")
    return 0 if stop.reached_at is not None or not reports_success(model, deployed) else 1


if __name__ == "__main__":
    sys.exit(main())
