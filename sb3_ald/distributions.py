"""Action distributions over one flat parameter tensor per sample.

Every policy head outputs a single tensor ``params [..., P]`` (called "logits" across the code)
that buffers, pipes and replay carry unchanged, whatever the action space. A distribution object
turns it into log-probabilities, entropies, KLs and actions, so the losses and the acting path
need no per-space branches: ``make_distribution(action_space)`` picks the object once.

Objects are stateless frozen dataclasses (cheap, picklable for actor processes, comparable).
Every method accepts any leading dims ``[...]`` and reduces over the action dims, so one sample
gives one number. Discrete kinds return long actions; float kinds return actions in the dtype of
``params`` (``action_dtype``, float32, for float32 policies). Box actions are unclipped: clipping
to the bounds happens when the env is stepped.
"""

import math
import operator
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import torch as th
import torch.nn.functional as F
from gymnasium import spaces

HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)


class ActionDistribution(ABC):
    """Interprets flat parameters ``[..., n_params]``; see the module docstring for the conventions.

    ``trust_region_kls`` gives the K parts of V-MPO's trust region, named by ``trust_region_names``,
    each with its own Lagrange multiplier (K = 1 for the discrete kinds).
    """

    action_dtype: ClassVar[th.dtype]
    trust_region_names: ClassVar[tuple[str, ...]] = ("policy",)

    @property
    @abstractmethod
    def n_params(self) -> int:
        """P, the size of the last dim of the parameter tensor."""

    @property
    @abstractmethod
    def action_shape(self) -> tuple[int, ...]:
        """Shape of one action: ``()`` for Discrete, ``(k,)`` for the other spaces."""

    @abstractmethod
    def log_prob(self, params: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """log pi(a) ``[...]`` of actions ``[..., *action_shape]``, summed over action dims."""

    @abstractmethod
    def entropy(self, params: th.Tensor) -> th.Tensor:
        """Entropy ``[...]``, summed over action dims."""

    @abstractmethod
    def kl(self, p_params: th.Tensor, q_params: th.Tensor) -> th.Tensor:
        """Closed-form KL(p || q) ``[...]``; callers detach the side that must not get gradient."""

    @abstractmethod
    def sample(self, params: th.Tensor, deterministic: bool = False) -> th.Tensor:
        """Actions ``[..., *action_shape]``; ``deterministic`` gives the mode."""

    def trust_region_kls(self, old_params: th.Tensor, params: th.Tensor) -> th.Tensor:
        """The K trust-region KLs ``[..., K]`` from the old policy to the new; here K = 1, KL(old || new)."""
        return self.kl(old_params, params).unsqueeze(-1)

    def m_step_log_prob(self, params: th.Tensor, old_params: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """The log-likelihood ``[...]`` that V-MPO's M-step maximises, weighted; here ``log_prob``.

        ``old_params`` (the target network's) gets no gradient.
        """
        return self.log_prob(params, actions)

    def _check(self, params: th.Tensor, name: str = "params") -> None:
        if params.shape[-1:] != (self.n_params,):
            raise ValueError(
                f"{name} must have shape [..., {self.n_params}] for {self}, got {tuple(params.shape)}"
            )


def _positive_int(name: str, value: int) -> int:
    value = operator.index(value)
    if value < 1:
        raise ValueError(f"{name} must be >= 1, got {value}")
    return value


# Categorical pieces shared by Categorical and MultiCategorical; log_softmax keeps large logits finite.
def _cat_log_prob(logits: th.Tensor, actions: th.Tensor) -> th.Tensor:
    return F.log_softmax(logits, dim=-1).gather(-1, actions.long().unsqueeze(-1)).squeeze(-1)


def _cat_entropy(logits: th.Tensor) -> th.Tensor:
    log_p = F.log_softmax(logits, dim=-1)
    return -(log_p.exp() * log_p).sum(dim=-1)


def _cat_kl(p_logits: th.Tensor, q_logits: th.Tensor) -> th.Tensor:
    p_log = F.log_softmax(p_logits, dim=-1)
    q_log = F.log_softmax(q_logits, dim=-1)
    return (p_log.exp() * (p_log - q_log)).sum(dim=-1)


def _gumbel_argmax(logits: th.Tensor, deterministic: bool) -> th.Tensor:
    # Gumbel-max: a few tensor ops instead of building a torch Categorical on every acting step.
    if deterministic:
        return logits.argmax(dim=-1)
    return (logits - th.empty_like(logits).exponential_().log()).argmax(dim=-1)


@dataclass(frozen=True)
class _OneParamPerUnit(ActionDistribution):
    """A distribution of size ``n`` with one parameter (logit) per unit: P = n."""

    n: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "n", _positive_int("n", self.n))

    @property
    def n_params(self) -> int:
        return self.n


@dataclass(frozen=True)
class Categorical(_OneParamPerUnit):
    """Discrete(n): P = n logits, long actions of shape ``()``."""

    action_dtype: ClassVar[th.dtype] = th.long

    @property
    def action_shape(self) -> tuple[int, ...]:
        return ()

    def log_prob(self, params: th.Tensor, actions: th.Tensor) -> th.Tensor:
        self._check(params)
        return _cat_log_prob(params, actions)

    def entropy(self, params: th.Tensor) -> th.Tensor:
        self._check(params)
        return _cat_entropy(params)

    def kl(self, p_params: th.Tensor, q_params: th.Tensor) -> th.Tensor:
        self._check(p_params, "p_params")
        self._check(q_params, "q_params")
        return _cat_kl(p_params, q_params)

    def sample(self, params: th.Tensor, deterministic: bool = False) -> th.Tensor:
        """Gumbel-max (argmax of logits + Gumbel noise): a few tensor ops, cheaper per acting step than
        building a ``torch.distributions.Categorical``."""
        self._check(params)
        return _gumbel_argmax(params, deterministic)


@dataclass(frozen=True)
class MultiCategorical(ActionDistribution):
    """MultiDiscrete(nvec): independent categoricals over ``params.split(nvec, -1)``; long ``[..., k]``."""

    nvec: tuple[int, ...]
    action_dtype: ClassVar[th.dtype] = th.long

    def __post_init__(self) -> None:
        nvec = tuple(_positive_int("every nvec entry", n) for n in self.nvec)
        if not nvec:
            raise ValueError("nvec must have at least one entry")
        object.__setattr__(self, "nvec", nvec)

    @property
    def n_params(self) -> int:
        return sum(self.nvec)

    @property
    def action_shape(self) -> tuple[int, ...]:
        return (len(self.nvec),)

    def _split(self, params: th.Tensor, name: str = "params") -> tuple[th.Tensor, ...]:
        self._check(params, name)
        return params.split(self.nvec, dim=-1)

    def log_prob(self, params: th.Tensor, actions: th.Tensor) -> th.Tensor:
        parts = self._split(params)
        return sum(_cat_log_prob(logits, actions[..., i]) for i, logits in enumerate(parts))

    def entropy(self, params: th.Tensor) -> th.Tensor:
        return sum(_cat_entropy(logits) for logits in self._split(params))

    def kl(self, p_params: th.Tensor, q_params: th.Tensor) -> th.Tensor:
        pairs = zip(self._split(p_params, "p_params"), self._split(q_params, "q_params"), strict=True)
        return sum(_cat_kl(p, q) for p, q in pairs)

    def sample(self, params: th.Tensor, deterministic: bool = False) -> th.Tensor:
        self._check(params)
        if not deterministic:  # one noise draw for all the components
            params = params - th.empty_like(params).exponential_().log()
        return th.stack([logits.argmax(dim=-1) for logits in params.split(self.nvec, dim=-1)], dim=-1)


@dataclass(frozen=True)
class Bernoulli(_OneParamPerUnit):
    """MultiBinary(n): n independent Bernoulli logits; float 0/1 actions ``[..., n]``."""

    action_dtype: ClassVar[th.dtype] = th.float32

    @property
    def action_shape(self) -> tuple[int, ...]:
        return (self.n,)

    def log_prob(self, params: th.Tensor, actions: th.Tensor) -> th.Tensor:
        self._check(params)
        a = actions.to(params.dtype)
        return (a * F.logsigmoid(params) + (1 - a) * F.logsigmoid(-params)).sum(dim=-1)

    def entropy(self, params: th.Tensor) -> th.Tensor:
        self._check(params)
        p = th.sigmoid(params)
        return -(p * F.logsigmoid(params) + (1 - p) * F.logsigmoid(-params)).sum(dim=-1)

    def kl(self, p_params: th.Tensor, q_params: th.Tensor) -> th.Tensor:
        self._check(p_params, "p_params")
        self._check(q_params, "q_params")
        # log sigmoid of both signs rather than sigmoid(p)(p - q) + softplus(q) - softplus(p): that
        # shorter form loses the small KLs of large logits to cancellation.
        p = th.sigmoid(p_params)
        on = F.logsigmoid(p_params) - F.logsigmoid(q_params)
        off = F.logsigmoid(-p_params) - F.logsigmoid(-q_params)
        return (p * on + (1 - p) * off).sum(dim=-1)

    def sample(self, params: th.Tensor, deterministic: bool = False) -> th.Tensor:
        self._check(params)
        if deterministic:
            return (params > 0).to(params.dtype)
        return (th.rand_like(params) < th.sigmoid(params)).to(params.dtype)


@dataclass(frozen=True)
class DiagGaussian(ActionDistribution):
    """Box of shape (d,): params = cat(mean, log_std) on the last dim (P = 2d); float ``[..., d]``.

    V-MPO's trust region is split as in MPO (Abdolmaleki et al. 2018; Song et al. 2019, sec. 4.2):
    ``mean`` moves the mean under the old covariance, ``cov`` the covariance at the old mean, so
    each gets its own epsilon and multiplier; the M-step's log-likelihood is split the same way.
    """

    d: int
    action_dtype: ClassVar[th.dtype] = th.float32
    trust_region_names: ClassVar[tuple[str, ...]] = ("mean", "cov")

    def __post_init__(self) -> None:
        object.__setattr__(self, "d", _positive_int("d", self.d))

    @property
    def n_params(self) -> int:
        return 2 * self.d

    @property
    def action_shape(self) -> tuple[int, ...]:
        return (self.d,)

    def _split(self, params: th.Tensor, name: str = "params") -> tuple[th.Tensor, th.Tensor]:
        self._check(params, name)
        mean, log_std = params.split(self.d, dim=-1)
        return mean, log_std

    def log_prob(self, params: th.Tensor, actions: th.Tensor) -> th.Tensor:
        mean, log_std = self._split(params)
        z = (actions - mean) * th.exp(-log_std)
        return (-0.5 * z**2 - log_std - HALF_LOG_2PI).sum(dim=-1)

    def entropy(self, params: th.Tensor) -> th.Tensor:
        _, log_std = self._split(params)
        return (log_std + 0.5 + HALF_LOG_2PI).sum(dim=-1)

    def kl(self, p_params: th.Tensor, q_params: th.Tensor) -> th.Tensor:
        p_mean, p_log_std = self._split(p_params, "p_params")
        q_mean, q_log_std = self._split(q_params, "q_params")
        # log(s_q / s_p) + (s_p^2 + (m_p - m_q)^2) / (2 s_q^2) - 1/2, per dim
        inv_var_q = th.exp(-2 * q_log_std)
        var_ratio = th.exp(2 * (p_log_std - q_log_std))
        return (q_log_std - p_log_std + 0.5 * (var_ratio + (p_mean - q_mean) ** 2 * inv_var_q - 1)).sum(-1)

    def sample(
        self, params: th.Tensor, deterministic: bool = False, noise: th.Tensor | None = None
    ) -> th.Tensor:
        """``mean + std * noise``, with ``noise`` standard normal draws of the mean's shape (None: fresh
        ones; :mod:`sb3_ald.noise` holds them over several steps)."""
        mean, log_std = self._split(params)
        if deterministic:
            return mean
        return mean + th.exp(log_std) * (th.randn_like(mean) if noise is None else noise)

    def m_step_log_prob(self, params: th.Tensor, old_params: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """MPO's decoupled M-step: log N(a; m, s_old) + log N(a; m_old, s) (Abdolmaleki et al. 2018,
        arXiv:1812.02256).

        The mean is fitted under the old std and the std about the old mean, as the trust region's parts
        hold them. With the joint log_prob the std fits what is left of the weighted actions after the mean
        has moved towards them, and where one action per state is all there is, that residual shrinks as
        the mean fits its samples: the std collapses without the return rising.
        """
        mean, log_std = self._split(params)
        old_mean, old_log_std = (x.detach() for x in self._split(old_params, "old_params"))
        z_mean = (actions - mean) * th.exp(-old_log_std)  # the two log N terms without building their params
        z_std = (actions - old_mean) * th.exp(-log_std)
        return (-0.5 * (z_mean**2 + z_std**2) - old_log_std - log_std - 2 * HALF_LOG_2PI).sum(dim=-1)

    def trust_region_kls(self, old_params: th.Tensor, params: th.Tensor) -> th.Tensor:
        """``[..., 2]``: KL(N(m_old, S_old) || N(m, S_old)) and KL(N(m_old, S_old) || N(m_old, S)).

        Their sum is not the full KL(old || new) unless the std did not move.
        """
        old_mean, old_log_std = self._split(old_params, "old_params")
        mean, log_std = self._split(params)
        mean_kl = 0.5 * ((mean - old_mean) ** 2 * th.exp(-2 * old_log_std)).sum(dim=-1)
        var_ratio = th.exp(2 * (old_log_std - log_std))  # s_old^2 / s^2
        cov_kl = 0.5 * (var_ratio - 1 + 2 * (log_std - old_log_std)).sum(dim=-1)
        return th.stack([mean_kl, cov_kl], dim=-1)


def env_actions(action_space: spaces.Space, actions: np.ndarray) -> np.ndarray:
    """What the env is stepped with: Box actions clipped to the bounds, as SB3 does (the unclipped
    action is what buffers store and losses score); other spaces' actions as they are."""
    if isinstance(action_space, spaces.Box):
        return np.clip(actions, action_space.low, action_space.high)
    return actions


SUPPORTED = "sb3-ald supports Discrete, MultiDiscrete, MultiBinary and Box (1-D) action spaces"


def make_distribution(action_space: spaces.Space) -> ActionDistribution:
    """The distribution for an action space; refuses what the flat-parameter convention cannot carry."""

    def refuse(why: str) -> ValueError:
        return ValueError(f"{SUPPORTED}; {why}, got {action_space}")

    if isinstance(action_space, spaces.Discrete):
        if int(action_space.start) != 0:
            raise refuse("Discrete needs start=0")
        return Categorical(int(action_space.n))
    if isinstance(action_space, spaces.MultiDiscrete):
        if action_space.nvec.ndim != 1:
            raise refuse("MultiDiscrete needs a 1-D nvec")
        if np.any(action_space.start != 0):
            raise refuse("MultiDiscrete needs start=0")
        return MultiCategorical(tuple(int(n) for n in action_space.nvec))
    if isinstance(action_space, spaces.MultiBinary):
        if len(action_space.shape) != 1:
            raise refuse("MultiBinary needs an int n (a 1-D shape)")
        return Bernoulli(int(action_space.shape[0]))
    if isinstance(action_space, spaces.Box):
        if len(action_space.shape) != 1:
            raise refuse("Box needs a 1-D shape")
        if not np.issubdtype(action_space.dtype, np.floating):
            raise refuse("Box needs a float dtype")
        return DiagGaussian(int(action_space.shape[0]))
    raise ValueError(f"{SUPPORTED}, got {action_space}")
