"""Held exploration noise: the acting Gaussian's standard-normal draw kept for ``noise_hold`` env steps.

Drawn afresh each step, a Gaussian's noise on a torque or a force averages out before the env has moved
far, so exploration stays near the mean's path; on PendulumNoVel-v1 RecurrentPPO explores with gSDE
resampled every 4 steps (rl-zoo3's ``sde_sample_freq: 4``) for the same reason. Holding each stream's draw
for ``hold`` steps, and drawing afresh at its episode starts, explores over longer stretches. Each action
is still ``mean + std * eps`` with ``eps`` standard normal, so the behaviour log-probabilities that
V-trace and the objectives take per step are those of the step's marginal, as SB3's gSDE treats its own.
On PendulumNoVel-v1 it lifts VMPO-LSTM, whose entry holds 4 steps, and not ALD
(``experiments/results/probes/held_noise.jsonl``).
"""

from __future__ import annotations

from typing import Any

import torch as th

from sb3_ald.checks import check_int
from sb3_ald.distributions import ActionDistribution, DiagGaussian


def check_noise_hold(noise_hold: int, dist: ActionDistribution) -> None:
    """Refuse a ``noise_hold`` that is not a positive int, or above 1 where the actions are not a Gaussian."""
    check_int("noise_hold", noise_hold, 1)
    if noise_hold > 1 and not isinstance(dist, DiagGaussian):
        raise ValueError(
            f"noise_hold holds a Gaussian's noise, for Box actions; this action space's distribution is "
            f"{type(dist).__name__}, so noise_hold must be 1, got {noise_hold}"
        )


class HeldNoise:
    """Each stream's standard-normal draw, redrawn every ``hold`` steps and at the stream's episode starts.

    :param hold: env steps each draw is held for (1: a fresh draw each step).
    :param dist: the acting copy's action distribution, a Gaussian.
    """

    def __init__(self, hold: int, dist: ActionDistribution) -> None:
        check_noise_hold(hold, dist)
        assert isinstance(dist, DiagGaussian)
        self.hold, self.dist = hold, dist
        self.noise: th.Tensor | None = None  # [streams, *action_shape], the draws being held
        self.age: th.Tensor | None = None  # [streams], steps each draw has acted

    def next(self, shape: tuple[int, ...], starts: th.Tensor | None, device: th.device) -> th.Tensor:
        """This step's noise, of ``shape`` ``[streams, *action_shape]``; ``starts`` [streams] marks the
        streams whose episode begins at this step (None: none)."""
        if self.noise is None or self.age is None or self.noise.shape != shape:
            self.noise, self.age = th.randn(shape, device=device), th.zeros(shape[0], dtype=th.long)
        else:
            redraw = self.age >= self.hold
            if starts is not None:
                redraw |= starts.cpu().to(th.bool)
            if redraw.any():
                fresh = th.randn(shape, device=device)
                held = redraw.to(device).view(-1, *[1] * (len(shape) - 1))
                self.noise = th.where(held, fresh, self.noise)
                self.age[redraw] = 0
        self.age += 1
        return self.noise

    def sample(self, params: th.Tensor, starts: th.Tensor | None) -> th.Tensor:
        """Actions ``mean + std * eps`` for ``params`` [streams, 2d], with this step's held ``eps``."""
        shape = (*params.shape[:-1], *self.dist.action_shape)
        return self.dist.sample(params, noise=self.next(shape, starts, params.device))

    def state_dict(self) -> dict[str, Any]:
        return {"noise": self.noise, "age": self.age}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.noise, self.age = state["noise"], state["age"]
