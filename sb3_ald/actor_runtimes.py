"""Which runtime an actor acts with: the one seam between :class:`~sb3_ald.actor.ActorLoop` and its model.

An actor holds the acting policy as a torch module, where published parameters land, and acts
through a runtime made from it by a factory ``(policy, seed) -> runtime``. A runtime has the
interface of :class:`sb3_ald.runtime.ActorRuntime` plus ``refresh()`` (the policy's parameters
changed: read them again). ``"numpy"`` mirrors the policy in :class:`~sb3_ald.runtime.NumpyActor`,
the fastest at batch 1; ``"torch"`` acts with the policy itself; ``"auto"`` takes numpy where it
can run the policy (an LSTM actor with a flatten extractor and its own value head) and torch
otherwise. A user's factory must be picklable (a module-level function or class) to reach actor
processes.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
import torch as th
from gymnasium import spaces

from sb3_ald.export import actor_metadata, example_observation, has_value_head, numpy_arrays, numpy_supports
from sb3_ald.observations import map_obs
from sb3_ald.policies import RecurrentSequencePolicy
from sb3_ald.runtime import ActorRuntime, NumpyActor, latency_us

RUNTIMES = ("auto", "numpy", "torch")


class ActingRuntime(ActorRuntime, Protocol):
    def refresh(self) -> None: ...


RuntimeFactory = Callable[[RecurrentSequencePolicy, int], ActingRuntime]


class TorchActor:
    """Acting with the torch policy itself (``act`` at batch 1); numpy in and out, torch state."""

    def __init__(self, policy: RecurrentSequencePolicy, seed: int) -> None:
        self.policy = policy.requires_grad_(False)  # it only acts: no autograd graph, no no_grad per step
        th.manual_seed(seed)

    def initial_state(self, n_envs: int = 1) -> Any:
        return self.policy.initial_acting_state(n_envs)

    def forward(
        self, obs: Any, state: Any, episode_start: np.ndarray | None = None
    ) -> tuple[np.ndarray, Any]:
        starts = None if episode_start is None else th.as_tensor(episode_start, dtype=th.float32)
        params, state = self.policy.act(map_obs(th.as_tensor, obs), starts, state)
        return params.numpy(), state

    def sample(self, params: np.ndarray, deterministic: bool = False) -> np.ndarray:
        return self.policy.action_dist.sample(th.from_numpy(params), deterministic).numpy()

    def values(self, obs: Any, state: Any) -> np.ndarray:
        return self.policy.terminal_values(map_obs(th.as_tensor, obs), state).numpy()

    def refresh(self) -> None:
        pass  # it is the policy


class NumpyMirror(NumpyActor):
    """A :class:`NumpyActor` that follows a live torch policy's parameters."""

    def __init__(self, policy: RecurrentSequencePolicy, seed: int) -> None:
        why = numpy_supports(policy)
        if why is not None:
            raise ValueError(why)
        self.policy = policy
        self._init(actor_metadata(policy), numpy_arrays(policy), seed)

    def refresh(self) -> None:
        self.load_arrays(numpy_arrays(self.policy))


def _numpy_refusal(policy: RecurrentSequencePolicy) -> str | None:
    """Why the numpy runtime cannot do all an actor needs (acting, and values at time limits), or None."""
    return numpy_supports(policy) or (
        None if has_value_head(policy) else "its value comes from a GTrXL critic"
    )


def _check_name(runtime: Any) -> None:
    if not callable(runtime) and runtime not in RUNTIMES:
        raise ValueError(
            f"actor_runtime must be one of {RUNTIMES} or a factory (policy, seed) -> runtime, got {runtime!r}"
        )


def make_runtime(runtime: str | RuntimeFactory, policy: RecurrentSequencePolicy, seed: int) -> ActingRuntime:
    """The runtime ``"auto"``, ``"numpy"``, ``"torch"`` or a factory gives for `policy`."""
    _check_name(runtime)
    if callable(runtime):
        return runtime(policy, seed)
    if runtime == "torch" or (runtime == "auto" and _numpy_refusal(policy) is not None):
        return TorchActor(policy, seed)
    return NumpyMirror(policy, seed)


def check_runtime(runtime: Any, policy: RecurrentSequencePolicy) -> None:
    """Refuse a runtime that cannot run `policy`, before any actor starts."""
    _check_name(runtime)
    why = _numpy_refusal(policy) if runtime == "numpy" else None
    if why is not None:
        raise ValueError(f"actor_runtime='numpy' cannot run {type(policy).__name__}: {why}")


def check_actor_latency(
    runtime: str | RuntimeFactory,
    policy: RecurrentSequencePolicy,
    observation_space: spaces.Space,
    budget_us: float,
) -> dict[str, float]:
    """The actor's p50 / p99 step latency at batch 1 on this machine; a ValueError if p99 is over budget."""
    actor = copy.deepcopy(policy).cpu().requires_grad_(False)
    acting = make_runtime(runtime, actor, seed=0)
    measured = latency_us(acting, example_observation(observation_space))
    if measured["p99_us"] > budget_us:
        raise ValueError(
            f"actor_latency_budget_us={budget_us:g}: the actor ({type(actor).__name__} through the "
            f"{type(acting).__name__} runtime) takes {measured['p99_us']:.1f} us per step at p99 "
            f"(p50 {measured['p50_us']:.1f} us) on this machine; use a smaller actor or a faster runtime"
        )
    return measured
