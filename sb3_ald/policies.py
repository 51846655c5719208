"""The paper's models as SB3 policies: the LSTM actor, the GTrXL learner and the Asymmetric actor-critic.

Every policy follows one recurrent contract, so the algorithms never look inside a model:

- ``initial_state(n)``: the state ``forward_sequence`` starts from, for ``n`` sequences;
- ``forward_sequence(obs [T, B, ...], episode_starts [T, B], state)``: logits, PopArt-normalised
  values and the final state (detached: no gradient crosses from one batch into the next) for a whole
  trajectory batch in one call (training, learner runner);
- ``act(obs [B, ...], episode_starts [B] or None, state)``: one acting step, logits only, on the lean
  path that batch-1 actors run (None: no episode starts); ``predict`` wraps it with SB3's signature.

"Logits" are the flat parameters of the action distribution (``action_dist``, one object per action
space: categorical, product of categoricals or Bernoullis, diagonal Gaussian), so nothing outside
reads them but through that object. Observations are a tensor or, for a ``Dict`` space, a dict of
tensors, preprocessed here as SB3 does (one-hot, image scaling) before the features extractor.

The acting state (what ``act``/``predict`` carry) is the whole state except for the Asymmetric
policy, whose GTrXL critic never acts: ``split_state``/``join_state`` separate the part a learner
carries from the part an actor carries. Recurrent state is never part of ``state_dict()``, so a
saved policy loads for any number of envs.
"""

from __future__ import annotations

from typing import Any, ClassVar, NamedTuple

import numpy as np
import torch as th
import torch.nn.functional as F
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.torch_layers import (
    BaseFeaturesExtractor,
    CombinedExtractor,
    FlattenExtractor,
    NatureCNN,
    create_mlp,
)
from stable_baselines3.common.type_aliases import Schedule
from torch import nn

from sb3_ald.distributions import ActionDistribution, DiagGaussian, env_actions, make_distribution
from sb3_ald.gtrxl import GTrXL, GTrXLMemory
from sb3_ald.lstm import LstmState, lstm_over_episodes, mask_lstm_state
from sb3_ald.observations import check_observation_space, leading_shape, map_obs, obs_batch_size
from sb3_ald.popart import PopArt


class SequenceOutput(NamedTuple):
    """What ``forward_sequence`` returns: ``logits`` [T, B, A], normalised ``values`` [T, B]."""

    logits: th.Tensor
    values: th.Tensor
    state: Any


class AsymmetricState(NamedTuple):
    """State of :class:`AsymmetricPolicy`: the acting LSTM's and the GTrXL critic's memory."""

    lstm: LstmState
    critic: GTrXLMemory


def cat_states(states: list[Any]) -> Any:
    """Concatenate recurrent states along their batch axis (LSTM, GTrXL memory, or both)."""
    first = states[0]
    if first is None:
        return None
    if isinstance(first, AsymmetricState):
        return AsymmetricState(cat_states([s.lstm for s in states]), cat_states([s.critic for s in states]))
    if isinstance(first, GTrXLMemory):
        return GTrXLMemory(
            th.cat([s.states for s in states], dim=2), th.cat([s.valid for s in states], dim=1)
        )
    return tuple(th.cat([s[i] for s in states], dim=1) for i in range(len(first)))


def index_state(state: Any, index: th.Tensor | slice) -> Any:
    """The batch columns `index` of a recurrent state."""
    if state is None:
        return None
    if isinstance(state, AsymmetricState):
        return AsymmetricState(index_state(state.lstm, index), index_state(state.critic, index))
    if isinstance(state, GTrXLMemory):
        return state.select(index)
    return tuple(x[:, index] for x in state)


def assign_state(state: Any, index: th.Tensor, values: Any) -> None:
    """Write `values` into the batch columns `index` of a recurrent state, in place."""
    if isinstance(state, AsymmetricState):
        assign_state(state.lstm, index, values.lstm)
        assign_state(state.critic, index, values.critic)
    elif isinstance(state, GTrXLMemory):
        state.states[:, :, index] = values.states
        state.valid[:, index] = values.valid
    else:
        for stored, new in zip(state, values, strict=True):
            stored[:, index] = new


def numpy_state(state: Any) -> Any:
    """A recurrent state (tensors or arrays in tuples / NamedTuples) as numpy copies, to pickle cheaply."""
    return map_state(
        state, lambda x: x.copy() if isinstance(x, np.ndarray) else x.detach().cpu().numpy().copy()
    )


def torch_state(state: Any, device: th.device | str = "cpu") -> Any:
    """A recurrent state of numpy arrays (or tensors) as tensors on `device`, copied."""
    return map_state(state, lambda x: th.tensor(x, device=device))  # a copy: Ray hands read-only arrays


def map_state(state: Any, fn: Any) -> Any:
    """`fn` applied to every array of a recurrent state, keeping its tuple / NamedTuple structure."""
    if state is None:
        return None
    if isinstance(state, tuple):
        mapped = [map_state(x, fn) for x in state]
        return type(state)(*mapped) if hasattr(state, "_fields") else tuple(mapped)
    return fn(state)


#: Adam's options that choose its implementation: a user who sets one keeps their choice
_ADAM_IMPLEMENTATIONS = frozenset({"fused", "foreach", "capturable", "differentiable"})


def fused_adam(optimizer_class: type[th.optim.Optimizer], kwargs: dict[str, Any]) -> dict[str, Any]:
    """``kwargs`` with Adam's fused kernel unless they choose an implementation: one kernel for all the
    parameters instead of about ten ops per parameter, which on CPU is where small models' updates go
    (the CartPoleNoVel entry's GTrXL, 27 tensors: 2.8 ms per Adam step, 0.6 ms fused)."""
    if optimizer_class is th.optim.Adam and not _ADAM_IMPLEMENTATIONS & kwargs.keys():
        return {**kwargs, "fused": True}
    return kwargs


def head_layers(net_arch: list[int] | dict[str, list[int]] | None) -> dict[str, list[int]]:
    """SB3's ``net_arch`` as the hidden widths before each head: ``{"pi": [...], "vf": [...]}``."""
    if net_arch is None:
        return {"pi": [], "vf": []}
    if isinstance(net_arch, dict):
        unknown = set(net_arch) - {"pi", "vf"}
        if unknown:
            raise ValueError(f"net_arch's keys must be 'pi' and 'vf', got {sorted(unknown)}")
        layers = {head: list(net_arch.get(head, [])) for head in ("pi", "vf")}
    elif isinstance(net_arch, (list, tuple)):
        layers = {"pi": list(net_arch), "vf": list(net_arch)}
    else:
        raise ValueError(f"net_arch must be a list of widths or dict(pi=[...], vf=[...]), got {net_arch!r}")
    for head, widths in layers.items():
        if not all(isinstance(w, (int, np.integer)) and not isinstance(w, bool) and w >= 1 for w in widths):
            raise ValueError(f"net_arch's {head} widths must be integers >= 1, got {widths!r}")
        layers[head] = [int(w) for w in widths]
    return layers


def activation_class(activation_fn: type[nn.Module] | str) -> type[nn.Module]:
    """An activation module class, or its name in ``torch.nn`` (``"ReLU"``), as a yaml preset has it.

    The heads build it with no arguments between two layers, so it must keep its input's shape: a
    module such as ``"Linear"`` or ``"GLU"`` is refused here rather than failing inside the network.
    """
    found = getattr(nn, activation_fn, None) if isinstance(activation_fn, str) else activation_fn
    if isinstance(found, type) and issubclass(found, nn.Module):
        probe = th.zeros(2, 4)
        try:
            if found()(probe).shape == probe.shape:
                return found
        except (TypeError, RuntimeError):
            pass
    raise ValueError(
        "activation_fn must be an nn.Module activation class that takes no arguments and keeps its "
        f"input's shape (ReLU, Tanh, ELU...), or its name in torch.nn, got {activation_fn!r}"
    )


class RecurrentSequencePolicy(BasePolicy):
    """Base of the three policies: features extractor, PopArt value head, SB3's ``predict``.

    :param observation_space: Box (vectors or images), Discrete, MultiDiscrete, MultiBinary, or a Dict
        of those.
    :param action_space: Discrete, MultiDiscrete, MultiBinary or a 1-D Box.
    :param lr_schedule: learning rate schedule (SB3's convention; the first value sets the optimizer).
    :param popart_decay: step size of the PopArt statistics of the value head.
    :param features_extractor_class: SB3 features extractor; None picks ``CombinedExtractor`` for a
        Dict space and ``FlattenExtractor`` otherwise (images too, as SB3's Mlp policies; pass
        ``NatureCNN`` or use a ``Cnn*`` alias for a CNN).
    :param log_std_init: initial log standard deviation of a Box action space's Gaussian.
    :param state_dependent_std: a Box action space's log std comes from the head (per state) rather
        than from one learned vector.
    :param net_arch: hidden layers between the model's output and its heads, as SB3's ``net_arch``: a
        list of widths for each of the policy and value heads, or ``dict(pi=[...], vf=[...])``. None
        or ``[]`` (the paper's models): each head is one linear layer on the model's output.
    :param activation_fn: activation after each of those hidden layers: a class, or its name in ``torch.nn``
        (``"ReLU"``), which is how a yaml preset gives it.
    """

    #: Whether ALD may use the policy as its learner (the model that is trained and never acts).
    is_learner: ClassVar[bool] = False

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        popart_decay: float = 3e-4,
        features_extractor_class: type[BaseFeaturesExtractor] | None = None,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        log_std_init: float = 0.0,
        state_dependent_std: bool = False,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] | str = nn.Tanh,
    ) -> None:
        check_observation_space(observation_space, type(self).__name__)
        self.net_arch = net_arch
        self.activation_fn = activation_class(activation_fn)
        self._head_layers = head_layers(net_arch)
        self.action_dist: ActionDistribution = make_distribution(action_space)
        if features_extractor_class is None:
            dict_obs = isinstance(observation_space, spaces.Dict)
            features_extractor_class = CombinedExtractor if dict_obs else FlattenExtractor
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            features_extractor_kwargs,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            normalize_images=normalize_images,
        )
        self.popart_decay = popart_decay
        self.log_std_init = log_std_init
        self.state_dependent_std = state_dependent_std
        self.features_extractor = self.make_features_extractor()
        self.features_dim = int(self.features_extractor.features_dim)  # numpy ints upset nn.LSTM
        # vectors skip SB3's preprocessing, which would only flatten them (images are scaled there)
        self._flat_box = (
            type(self.features_extractor) is FlattenExtractor
            and isinstance(observation_space, spaces.Box)
            and not (normalize_images and is_image_space(observation_space, check_channels=False))
        )
        self.policy_mlp: nn.Sequential | None
        self.value_mlp: nn.Sequential | None
        self.value_net: PopArt
        self._build()
        self.optimizer = self.optimizer_class(
            self.parameters(), lr=lr_schedule(1), **fused_adam(self.optimizer_class, self.optimizer_kwargs)
        )

    def _build(self) -> None:
        raise NotImplementedError

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            lr_schedule=self._dummy_schedule,  # the algorithm owns the schedule; this one only pickles
            popart_decay=self.popart_decay,
            features_extractor_class=self.features_extractor_class,
            features_extractor_kwargs=self.features_extractor_kwargs,
            optimizer_class=self.optimizer_class,
            optimizer_kwargs=self.optimizer_kwargs,
            log_std_init=self.log_std_init,
            state_dependent_std=self.state_dependent_std,
            net_arch=self.net_arch,
            activation_fn=self.activation_fn,
        )
        return data

    def _hidden_layers(self, head: str, input_dim: int) -> tuple[nn.Sequential | None, int]:
        """The hidden layers before head `head` ("pi" or "vf"), or None without any; and their width.

        None rather than an empty Sequential keeps the paper's models' hot path free of module calls.
        """
        widths = self._head_layers[head]
        if not widths:
            return None, input_dim
        return nn.Sequential(*create_mlp(input_dim, -1, widths, self.activation_fn)), widths[-1]

    def _build_head(self, hidden_dim: int) -> None:
        """The policy head: the distribution's flat parameters from the model's output.

        A Gaussian's log std is one learned vector unless ``state_dependent_std``.
        """
        self.policy_mlp, hidden_dim = self._hidden_layers("pi", hidden_dim)
        dist, self.log_std = self.action_dist, None
        if isinstance(dist, DiagGaussian) and not self.state_dependent_std:
            self.action_net = nn.Linear(hidden_dim, dist.d)
            self.log_std = nn.Parameter(th.full((dist.d,), float(self.log_std_init)))
        else:
            self.action_net = nn.Linear(hidden_dim, dist.n_params)
            if isinstance(dist, DiagGaussian):
                with th.no_grad():
                    self.action_net.bias[dist.d :] = self.log_std_init

    def _build_value(self, hidden_dim: int) -> None:
        """The value head: hidden layers, then the PopArt layer, whose statistics map values to returns."""
        self.value_mlp, hidden_dim = self._hidden_layers("vf", hidden_dim)
        self.value_net = PopArt(hidden_dim, decay=self.popart_decay)

    def value_head(self, hidden: th.Tensor) -> th.Tensor:
        """PopArt-normalised values of the value model's output `hidden` [..., H]."""
        return self.value_net(hidden if self.value_mlp is None else self.value_mlp(hidden))

    def _head(self, hidden: th.Tensor) -> th.Tensor:
        if self.policy_mlp is not None:
            hidden = self.policy_mlp(hidden)
        # F.linear rather than the module call: the call's hooks machinery costs as much as the product
        out = F.linear(hidden, self.action_net.weight, self.action_net.bias)
        if self.log_std is None:
            return out
        return th.cat([out, self.log_std.expand_as(out)], dim=-1)

    def _features(self, obs: Any, leading: tuple[int, ...]) -> th.Tensor:
        """Features of observations with any leading dims, e.g. [T, B, ...] -> [T, B, F]."""
        if self._flat_box:  # what FlattenExtractor does to a Box, without its per-call overhead
            return obs.reshape(*leading, -1).float()
        space = self.observation_space
        if isinstance(obs, dict):
            flat = {key: value.reshape(-1, *space[key].shape) for key, value in obs.items()}
        else:
            flat = obs.reshape(-1, *space.shape)
        return self.extract_features(flat, self.features_extractor).view(*leading, -1)

    # The recurrent contract, implemented by each policy.
    def initial_state(self, n_seq: int) -> Any:
        raise NotImplementedError

    def forward_sequence(self, obs: th.Tensor, episode_starts: th.Tensor, state: Any) -> SequenceOutput:
        raise NotImplementedError

    def act(self, obs: th.Tensor, episode_starts: th.Tensor | None, state: Any) -> tuple[th.Tensor, Any]:
        raise NotImplementedError

    def split_state(self, state: Any) -> tuple[Any, Any]:
        """(acting part, learner-only part) of a full state; the latter is None but for Asymmetric."""
        return state, None

    def join_state(self, acting_state: Any, learner_state: Any) -> Any:
        return acting_state

    def initial_acting_state(self, n_seq: int) -> Any:
        return self.split_state(self.initial_state(n_seq))[0]

    def _predict(self, observation: Any, deterministic: bool = False) -> th.Tensor:
        """Actions for observations [B, ...] from a fresh state (SB3's stateless entry point)."""
        n = obs_batch_size(observation)
        device = self.action_net.weight.device
        logits, _ = self.act(observation, th.ones(n, device=device), self.initial_acting_state(n))
        return self.action_dist.sample(logits, deterministic)

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, Any]:
        """SB3's recurrent ``predict``: actions and the next acting state, for one or a batch of observations.

        As RecurrentPPO: a single observation gives a single action (a 0-d array for Discrete), the
        state comes back as numpy arrays (tensors are accepted too), ``state=None`` starts every
        sequence afresh and ``episode_start[i]`` resets sequence ``i`` first; channel-last images
        and Dict observations go through SB3's ``obs_to_tensor``; Box actions are clipped to the
        bounds. A flat vector observation takes a lean path (what batch-1 actors pay per step). The
        modules hold no dropout or batch norm, so the training mode is not toggled.
        """
        if isinstance(observation, tuple) and len(observation) == 2 and isinstance(observation[1], dict):
            raise ValueError(
                "predict() got a tuple (obs, info), which is what a gymnasium env's reset() returns: you "
                "are probably mixing Gym API with SB3 VecEnv API. Pass the observation alone "
                "(obs, _ = env.reset()); a VecEnv's reset() returns it alone."
            )
        device = self.action_net.weight.device  # BaseModel.device walks the parameters
        shape = self.observation_space.shape
        if (
            self._flat_box
            and isinstance(observation, np.ndarray)
            and observation.shape[-len(shape) :] == shape
        ):
            vectorized = observation.shape != shape
            obs = th.as_tensor(observation).to(device).reshape(-1, *shape)
        else:
            obs, vectorized = self.obs_to_tensor(observation)
        n = obs_batch_size(obs)
        with th.no_grad():
            if state is None:
                state = self.initial_acting_state(n)
            else:  # numpy as returned (no copy), or tensors
                state = map_state(state, lambda x: th.as_tensor(x, device=device))
            starts = None
            if episode_start is not None and np.any(episode_start):
                starts = th.as_tensor(np.asarray(episode_start, dtype=np.float32).reshape(n)).to(device)
            logits, state = self.act(obs, starts, state)
            actions = env_actions(
                self.action_space, self.action_dist.sample(logits, deterministic).cpu().numpy()
            )
        if not vectorized:
            actions = actions.squeeze(axis=0)  # a 0-d array for Discrete, as SB3 returns
        return actions, map_state(state, lambda x: x.cpu().numpy())

    def terminal_values(self, obs: th.Tensor, acting_state: Any) -> th.Tensor:
        """Unnormalised values [K] of observations that continue the episodes in `acting_state`.

        Used to bootstrap at a time limit. A learner-only state (the Asymmetric critic's memory) is
        not known to the actor, so it starts empty here.
        """
        n = obs_batch_size(obs)
        return self.state_values(
            obs, self.join_state(acting_state, self.split_state(self.initial_state(n))[1])
        )

    def state_values(self, obs: th.Tensor, state: Any) -> th.Tensor:
        """Unnormalised values [K] of observations [K, ...] continuing the sequences of the full `state`."""
        n = obs_batch_size(obs)
        device = self.action_net.weight.device
        values = self.forward_sequence(map_obs(lambda x: x[None], obs), th.zeros(1, n, device=device), state)
        values = values.values[0]
        return self.value_net.unnormalise(values)

    def predict_values(self, obs: th.Tensor, episode_starts: th.Tensor, state: Any) -> th.Tensor:
        """Unnormalised values [T, B] of a sequence batch, through the PopArt statistics."""
        return self.value_net.unnormalise(self.forward_sequence(obs, episode_starts, state).values)


class LstmPolicy(RecurrentSequencePolicy):
    """The actor: one LSTM layer with policy logits and a value head on the same LSTM output.

    The value head is not detached from the LSTM (unlike sb3-contrib's ``shared_lstm``), so value
    distillation shapes the actor's representation too. ``net_arch`` puts hidden layers between the
    LSTM and each head, as RecurrentPPO's ``net_arch`` does (the paper's actor has none).

    :param lstm_hidden_size: LSTM width (the paper: 32 for I-Maze, 128 for Meta-Fetch).
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        lstm_hidden_size: int = 32,
        **kwargs: Any,
    ) -> None:
        if lstm_hidden_size < 1:
            raise ValueError(f"lstm_hidden_size must be >= 1, got {lstm_hidden_size}")
        self.lstm_hidden_size = lstm_hidden_size
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)

    def _build(self) -> None:
        self._build_actor()
        self._build_value(self.lstm_hidden_size)

    def _build_actor(self) -> None:
        self.lstm = nn.LSTM(self.features_dim, self.lstm_hidden_size)
        self._build_head(self.lstm_hidden_size)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), "lstm_hidden_size": self.lstm_hidden_size}

    def initial_state(self, n_seq: int) -> LstmState:
        zeros = th.zeros(1, n_seq, self.lstm_hidden_size, device=self.device)
        return zeros, zeros.clone()

    def _lstm_step(self, features: th.Tensor, state: LstmState) -> LstmState:
        lstm = self.lstm
        h, c = th.lstm_cell(
            features,
            (state[0][0], state[1][0]),
            lstm.weight_ih_l0,
            lstm.weight_hh_l0,
            lstm.bias_ih_l0,
            lstm.bias_hh_l0,
        )
        return h[None], c[None]

    def lstm_sequence(
        self, features: th.Tensor, episode_starts: th.Tensor, state: LstmState
    ) -> tuple[th.Tensor, LstmState]:
        """LSTM over [T, B, F] features, resetting the state where an episode starts
        (:func:`~sb3_ald.lstm.lstm_over_episodes`: one fused call, however the episodes fall)."""
        return lstm_over_episodes(self.lstm, features, episode_starts, state)

    def forward_sequence(self, obs: th.Tensor, episode_starts: th.Tensor, state: LstmState) -> SequenceOutput:
        hidden, state = self.lstm_sequence(
            self._features(obs, leading_shape(obs, 2)), episode_starts.float(), state
        )
        return SequenceOutput(self._head(hidden), self.value_head(hidden), state)

    def act(
        self, obs: th.Tensor, episode_starts: th.Tensor | None, state: LstmState
    ) -> tuple[th.Tensor, LstmState]:
        if episode_starts is not None:
            state = mask_lstm_state(state, episode_starts)
        state = self._lstm_step(self._features(obs, leading_shape(obs, 1)), state)
        return self._head(state[0][0]), state


class GTrXLPolicy(RecurrentSequencePolicy):
    """The learner (and the transformer baseline): observation encoder -> GTrXL -> logits and PopArt value.

    The encoder is the features extractor followed by the GTrXL's input projection.

    :param d_model: GTrXL width (the paper: 256).
    :param n_layers: GTrXL layers (the paper: 2 for I-Maze 9, 4 for I-Maze 15 and Meta-Fetch).
    :param n_heads: attention heads (the paper: 8).
    :param head_dim: width of each head (the paper: 32).
    :param mem_len: memory per layer (the paper: 64).
    :param gate_bias: update-gate bias (the paper: 2).
    :param mlp_dim: hidden width of each layer's MLP (default ``d_model``).
    :param sliding_window: attend to ``mem_len`` steps back in training as in acting (see
        :class:`~sb3_ald.gtrxl.GTrXL`); off by default, as the paper's Transformer-XL trains.
    :param input_conv: steps of embedded input each position reads before the first layer (a causal
        convolution, see :class:`~sb3_ald.gtrxl.GTrXL`); 1, none, as in the paper.
    """

    is_learner = True

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        d_model: int = 256,
        n_layers: int = 2,
        n_heads: int = 8,
        head_dim: int = 32,
        mem_len: int = 64,
        gate_bias: float = 2.0,
        mlp_dim: int | None = None,
        sliding_window: bool = False,
        input_conv: int = 1,
        **kwargs: Any,
    ) -> None:
        self.gtrxl_kwargs = dict(
            d_model=d_model,
            n_layers=n_layers,
            n_heads=n_heads,
            head_dim=head_dim,
            mem_len=mem_len,
            gate_bias=gate_bias,
            mlp_dim=mlp_dim,
            sliding_window=sliding_window,
            input_conv=input_conv,
        )
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)

    def _build(self) -> None:
        self.gtrxl = GTrXL(self.features_dim, **self.gtrxl_kwargs)
        self._build_head(self.gtrxl.d_model)
        self._build_value(self.gtrxl.d_model)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), **self.gtrxl_kwargs}

    def initial_state(self, n_seq: int) -> GTrXLMemory:
        return self.gtrxl.initial_memory(n_seq, self.device)

    def forward_sequence(
        self, obs: th.Tensor, episode_starts: th.Tensor, state: GTrXLMemory
    ) -> SequenceOutput:
        hidden, state = self.gtrxl(self._features(obs, leading_shape(obs, 2)), state, episode_starts)
        return SequenceOutput(self._head(hidden), self.value_head(hidden), state)

    def act(
        self, obs: th.Tensor, episode_starts: th.Tensor | None, state: GTrXLMemory
    ) -> tuple[th.Tensor, GTrXLMemory]:
        n = obs_batch_size(obs)
        if episode_starts is None:
            episode_starts = th.zeros(n, device=self.action_net.weight.device)
        hidden, state = self.gtrxl(self._features(obs, (1, n)), state, episode_starts[None])
        return self._head(hidden[0]), state


class AsymmetricPolicy(LstmPolicy):
    """The Asymm. AC baseline: the LSTM actor's policy with a GTrXL value function.

    Acting runs the LSTM only (the critic's cost stays on the learner, as in the paper); the
    critic's memory is the learner-only part of the state.

    :param lstm_hidden_size: LSTM width of the actor.
    :param critic_kwargs: GTrXL arguments of the critic (``d_model``, ``n_layers``, ...; defaults as
        for :class:`GTrXLPolicy`).
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        lstm_hidden_size: int = 32,
        critic_kwargs: dict[str, Any] | None = None,
        **kwargs: Any,
    ) -> None:
        self.critic_kwargs = dict(critic_kwargs or {})
        super().__init__(
            observation_space, action_space, lr_schedule, lstm_hidden_size=lstm_hidden_size, **kwargs
        )

    def _build(self) -> None:
        self._build_actor()
        self.critic = GTrXL(self.features_dim, **self.critic_kwargs)
        self._build_value(self.critic.d_model)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), "critic_kwargs": self.critic_kwargs}

    def initial_state(self, n_seq: int) -> AsymmetricState:
        return AsymmetricState(super().initial_state(n_seq), self.critic.initial_memory(n_seq, self.device))

    def split_state(self, state: AsymmetricState) -> tuple[LstmState, GTrXLMemory]:
        return state.lstm, state.critic

    def join_state(self, acting_state: LstmState, learner_state: GTrXLMemory) -> AsymmetricState:
        return AsymmetricState(acting_state, learner_state)

    def forward_sequence(
        self, obs: th.Tensor, episode_starts: th.Tensor, state: AsymmetricState
    ) -> SequenceOutput:
        features = self._features(obs, leading_shape(obs, 2))
        hidden, lstm_state = self.lstm_sequence(features, episode_starts.float(), state.lstm)
        critic_hidden, critic_state = self.critic(features, state.critic, episode_starts)
        values = self.value_head(critic_hidden)
        return SequenceOutput(self._head(hidden), values, AsymmetricState(lstm_state, critic_state))


class _NatureCNNByDefault:
    """Mixed in before a policy: SB3's ``NatureCNN`` becomes its default features extractor (images)."""

    def __init__(
        self, *args: Any, features_extractor_class: type[BaseFeaturesExtractor] = NatureCNN, **kwargs: Any
    ) -> None:
        super().__init__(*args, features_extractor_class=features_extractor_class, **kwargs)  # type: ignore[call-arg]


class CnnLstmPolicy(_NatureCNNByDefault, LstmPolicy):
    """:class:`LstmPolicy` with SB3's ``NatureCNN`` as its default features extractor."""


class CnnGTrXLPolicy(_NatureCNNByDefault, GTrXLPolicy):
    """:class:`GTrXLPolicy` with SB3's ``NatureCNN`` as its default features extractor."""


class CnnAsymmetricPolicy(_NatureCNNByDefault, AsymmetricPolicy):
    """:class:`AsymmetricPolicy` with SB3's ``NatureCNN`` as its default features extractor."""


# The names SB3 users type: the Mlp and MultiInput ones are the policies themselves, whose default
# extractor already follows the observation space (Flatten, or Combined for a Dict).
POLICY_ALIASES: dict[str, type[BasePolicy]] = {
    "LstmPolicy": LstmPolicy,
    "MlpLstmPolicy": LstmPolicy,
    "CnnLstmPolicy": CnnLstmPolicy,
    "MultiInputLstmPolicy": LstmPolicy,
    "GTrXLPolicy": GTrXLPolicy,
    "MlpGTrXLPolicy": GTrXLPolicy,
    "CnnGTrXLPolicy": CnnGTrXLPolicy,
    "MultiInputGTrXLPolicy": GTrXLPolicy,
    "AsymmetricPolicy": AsymmetricPolicy,
    "MlpAsymmetricPolicy": AsymmetricPolicy,
    "CnnAsymmetricPolicy": CnnAsymmetricPolicy,
    "MultiInputAsymmetricPolicy": AsymmetricPolicy,
}
