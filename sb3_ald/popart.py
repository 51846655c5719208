"""PopArt value normalisation (van Hasselt et al. 2016; Hessel et al. 2019).

The value head predicts values in a normalised space; running statistics of the value targets
map them back. When the statistics change, the final linear layer is rescaled so that the
unnormalised predictions are preserved ("Preserving Outputs Precisely").
"""

import torch as th
from torch import nn


class PopArt(nn.Module):
    """Final value layer with PopArt normalisation.

    ``forward`` returns the *normalised* value with the trailing unit dim squeezed
    (``[..., in_features] -> [...]``); ``unnormalise`` maps it to the return scale. Train it with
    ``normalised_value_loss`` after calling ``update`` with the batch's targets, and divide
    advantages by ``std`` so the policy loss is scale-invariant too.

    The statistics start at mean 0 and second moment 1 (sigma 1) and the n-th update moves them with
    step size ``max(decay, 1 / n)``: a plain average of the batches seen until ``n = 1 / decay``, an
    exponential moving average after. Without that warm-up sigma would stay near its initial 1 for
    thousands of updates, and advantages of a sparse-reward task (std ~0.01) would reach V-MPO's
    temperature unnormalised, which stalls learning. They are persistent buffers, so they are saved
    with the ``state_dict`` and follow ``.to()``/``share_memory()``.

    :param in_features: size of the features fed to the value layer
    :param decay: step size of the moving averages, in (0, 1)
    :param eps: lower bound on the variance, so sigma >= sqrt(eps) when the targets are constant
    :param linear: an existing ``nn.Linear(in_features, 1)`` to take over instead of creating one
    """

    mu: th.Tensor
    nu: th.Tensor
    count: th.Tensor

    def __init__(
        self,
        in_features: int,
        decay: float = 3e-4,
        eps: float = 1e-4,
        linear: nn.Linear | None = None,
    ) -> None:
        super().__init__()
        if not 0.0 < decay < 1.0:
            raise ValueError(f"decay must be in (0, 1), got decay={decay}")
        if eps <= 0:
            raise ValueError(f"eps must be > 0, got eps={eps}")
        if linear is None:
            linear = nn.Linear(in_features, 1)
        elif linear.in_features != in_features or linear.out_features != 1:
            raise ValueError(
                f"linear must be nn.Linear({in_features}, 1), "
                f"got nn.Linear({linear.in_features}, {linear.out_features})"
            )
        if linear.bias is None:
            raise ValueError("linear must have a bias, PopArt shifts it when the mean changes")
        self.linear = linear
        self.decay = decay
        self.eps = eps
        self.register_buffer("mu", th.zeros(()))
        self.register_buffer("nu", th.ones(()))
        # a float, like every other entry of the state dict (SB3's tools randomise or average them)
        self.register_buffer("count", th.zeros(()))

    @property
    def mean(self) -> th.Tensor:
        """Running mean of the unnormalised targets."""
        return self.mu

    @property
    def std(self) -> th.Tensor:
        """Running standard deviation ``sqrt(max(nu - mu^2, eps))``."""
        return self._sigma(self.mu, self.nu)

    def _sigma(self, mu: th.Tensor, nu: th.Tensor) -> th.Tensor:
        return th.sqrt(th.clamp(nu - mu**2, min=self.eps))

    def forward(self, features: th.Tensor) -> th.Tensor:
        """Normalised value, shape ``features.shape[:-1]``."""
        return self.linear(features).squeeze(-1)

    def normalise(self, targets: th.Tensor) -> th.Tensor:
        return (targets - self.mean) / self.std

    def unnormalise(self, normalised_values: th.Tensor) -> th.Tensor:
        return normalised_values * self.std + self.mean

    def normalised_value_loss(self, normalised_pred: th.Tensor, targets: th.Tensor) -> th.Tensor:
        """``0.5 * mean((normalise(targets) - pred)^2)``; the targets get no gradient."""
        if normalised_pred.shape != targets.shape:
            raise ValueError(
                f"normalised_pred shape {tuple(normalised_pred.shape)} != "
                f"targets shape {tuple(targets.shape)}"
            )
        return 0.5 * ((self.normalise(targets.detach()) - normalised_pred) ** 2).mean()

    def _next_statistics(self, targets: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        targets = targets.detach().to(self.mu).flatten()
        step = max(self.decay, 1.0 / (self.count.item() + 1))
        new_mu = (1.0 - step) * self.mu + step * targets.mean()
        new_nu = (1.0 - step) * self.nu + step * (targets**2).mean()
        return new_mu, new_nu

    @th.no_grad()
    def update_stays_finite(self, targets: th.Tensor) -> bool:
        """Whether :meth:`update` with these targets leaves the statistics finite (huge returns
        overflow the second moment in float32)."""
        new_mu, new_nu = self._next_statistics(targets)
        return bool(th.isfinite(new_mu) and th.isfinite(new_nu) and th.isfinite(self._sigma(new_mu, new_nu)))

    @th.no_grad()
    def update(self, targets: th.Tensor) -> None:
        """Move the statistics towards a batch of unnormalised targets, preserving outputs.

        The layer is rescaled in place (same Parameter objects and storage), so parameters shared
        with other threads or processes (HOGWILD!) stay shared.
        """
        if targets.numel() == 0:
            raise ValueError("targets must not be empty")
        new_mu, new_nu = self._next_statistics(targets)
        self._rescale(new_mu, new_nu)
        self.count += 1

    @th.no_grad()
    def set_statistics(self, mu: th.Tensor, nu: th.Tensor, count: th.Tensor) -> None:
        """Take another PopArt's statistics, rescaling the layer so that unnormalised outputs are kept.

        The distilled actor follows the learner's statistics this way: its value head keeps
        predicting the same returns when the learner's scale moves.
        """
        self._rescale(mu.to(self.mu), nu.to(self.nu))
        self.count.copy_(count)

    def _rescale(self, new_mu: th.Tensor, new_nu: th.Tensor) -> None:
        old_mu, old_sigma = self.mu.clone(), self.std
        new_sigma = self._sigma(new_mu, new_nu)
        # sigma' (W' x + b') + mu' == sigma (W x + b) + mu. Through .data: a distill worker's backward
        # may hold the actor's layer, and HOGWILD! lets it see the rescale rather than fail.
        self.linear.weight.data.mul_(old_sigma / new_sigma)
        self.linear.bias.data.mul_(old_sigma).add_(old_mu - new_mu).div_(new_sigma)
        self.mu.copy_(new_mu)
        self.nu.copy_(new_nu)
