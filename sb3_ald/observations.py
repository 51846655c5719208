"""Observations as the buffers, trajectories, replay and pipes carry them: one array, or a dict of arrays.

A ``Dict`` observation space travels as a dict of arrays (one per key) through every buffer, so the
few operations on observations (allocate, write a step, index, concatenate) go through the helpers
here instead of a branch at every site. Observations are stored raw, as the env (or SB3's
``VecTransposeImage``) gives them: the policy preprocesses them (one-hot, image scaling) as SB3 does.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space, is_image_space_channels_first
from stable_baselines3.common.vec_env import VecTransposeImage

Obs = Any  # an array or tensor, or a dict of them keyed as the Dict space
SUPPORTED = "Box, Discrete, MultiDiscrete, MultiBinary and Dict (of those)"


def check_observation_space(space: spaces.Space, owner: str) -> None:
    """Refuse, naming the space, what SB3's extractors cannot take (Tuple, nested Dict, Text, ...)."""
    leaves = space.spaces.values() if isinstance(space, spaces.Dict) else [space]
    simple = (spaces.Box, spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary)
    for leaf in leaves:
        if not isinstance(leaf, simple):
            raise ValueError(
                f"{owner} supports {SUPPORTED} observation spaces, got {space}{_wrapper_hint(space)}"
            )


def _wrapper_hint(space: spaces.Space) -> str:
    """What to do with a Dict that has text in it (MiniGrid's mission), or a space gymnasium can flatten
    (a Tuple, a nested Dict: popgym's Autoencode)."""
    if isinstance(space, spaces.Dict):
        # gymnasium's Text and MiniGrid's MissionSpace (not a Text) both hold strings
        text = [key for key, leaf in space.spaces.items() if getattr(leaf.dtype, "kind", None) == "U"]
        if text:
            return (
                f"; gymnasium.wrappers.FilterObservation drops the text keys {text}"
                " (MiniGrid: minigrid.wrappers.ImgObsWrapper keeps the image alone)"
            )
    try:
        spaces.flatten_space(space)
    except (NotImplementedError, ValueError, TypeError):
        return ""
    return "; gymnasium.wrappers.FlattenObservation turns it into a Box"


def map_obs(fn: Callable[[Any], Any], obs: Obs) -> Obs:
    """``fn`` applied to the array, or to each array of a dict observation."""
    if isinstance(obs, dict):
        return {key: fn(value) for key, value in obs.items()}
    return fn(obs)


def zip_obs(fn: Callable[..., Any], first: Obs, *others: Obs) -> Obs:
    """``fn`` over matching arrays of several observations (same keys)."""
    if isinstance(first, dict):
        return {key: fn(value, *(other[key] for other in others)) for key, value in first.items()}
    return fn(first, *others)


def assign_obs(target: Obs, index: Any, value: Obs) -> None:
    """``target[index] = value``, key by key for dict observations (numpy values into tensors too)."""
    if isinstance(target, dict):
        for key, stored in target.items():
            stored[index] = _like(stored, value[key])
    else:
        target[index] = _like(target, value)


def index_obs(obs: Obs, index: Any) -> Obs:
    """``obs[index]``, key by key for dict observations."""
    return map_obs(lambda x: x[index], obs)


def _like(target: Any, value: Any) -> Any:
    # tensors stay tensors (on their device); env observations (numpy, lists) become tensors
    if isinstance(target, th.Tensor) and not isinstance(value, th.Tensor):
        return th.as_tensor(np.asarray(value))
    return value


def leading_shape(obs: Obs, n: int) -> tuple[int, ...]:
    """The first ``n`` dims of the observations (the same for every key of a dict)."""
    first = next(iter(obs.values())) if isinstance(obs, dict) else obs
    return tuple(first.shape[:n])


def obs_batch_size(obs: Obs, dim: int = 0) -> int:
    return leading_shape(obs, dim + 1)[dim]


def storage_dtype(space: spaces.Space) -> np.dtype:
    """uint8 Boxes (images) stay uint8, so a replay of images costs a quarter; the rest is float32."""
    if isinstance(space, spaces.Box) and space.dtype == np.uint8:
        return np.dtype(np.uint8)
    return np.dtype(np.float32)


def numpy_obs_zeros(space: spaces.Space, leading: tuple[int, ...]) -> Obs:
    """Zeros for observations of ``space`` with ``leading`` dims, as numpy arrays."""
    if isinstance(space, spaces.Dict):
        return {key: numpy_obs_zeros(sub, leading) for key, sub in space.spaces.items()}
    return np.zeros((*leading, *space.shape), storage_dtype(space))


def obs_zeros(space: spaces.Space, leading: tuple[int, ...], device: th.device | str = "cpu") -> Obs:
    """Zeros for observations of ``space`` with ``leading`` dims, as tensors on ``device``."""
    return map_obs(lambda x: th.as_tensor(x, device=device), numpy_obs_zeros(space, leading))


def obs_as_tensor(obs: Obs, device: th.device | str = "cpu") -> Obs:
    return map_obs(lambda x: th.as_tensor(x, device=device), obs)


def stack_obs(observations: list[Obs], axis: int) -> Obs:
    """numpy observations stacked along ``axis`` (key by key for dicts)."""
    return zip_obs(lambda *xs: np.stack(xs, axis=axis), *observations)


def cat_obs(observations: list[Obs], dim: int) -> Obs:
    """Tensor observations concatenated along ``dim``."""
    return zip_obs(lambda *xs: th.cat(xs, dim=dim), *observations)


def transposer(env_space: spaces.Space, policy_space: spaces.Space) -> Callable[[Obs], Obs] | None:
    """What turns the env's observations into the policy's, where SB3 transposed channel-last images
    (``VecTransposeImage``); None when they already match. Actors, which step raw envs, use it."""
    if isinstance(env_space, spaces.Dict):
        moves = {key: _needs_transpose(sub, policy_space[key]) for key, sub in env_space.spaces.items()}
        if not any(moves.values()):
            return None
        transpose = VecTransposeImage.transpose_image
        return lambda obs: {key: transpose(v) if moves[key] else v for key, v in obs.items()}
    return VecTransposeImage.transpose_image if _needs_transpose(env_space, policy_space) else None


def _needs_transpose(env_space: spaces.Space, policy_space: spaces.Space) -> bool:
    return (
        is_image_space(env_space)
        and not is_image_space_channels_first(env_space)  # type: ignore[arg-type]
        and env_space.shape != policy_space.shape
    )
