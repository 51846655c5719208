"""The deployable actor outside the training code: numpy alone, ONNX Runtime, or TorchScript.

``python -m sb3_ald.export`` (:mod:`sb3_ald.export`) writes a trained LSTM actor as one file; this
module runs it. :class:`NumpyActor` imports numpy only, so it runs where torch is not installed (a
robot, a game client, an edge box) and, at batch 1, faster than torch does: a torch call costs
microseconds of dispatch per operator, which an LSTM of 32 units does not amortise.

Every runtime follows one interface (:class:`ActorRuntime`), which the training code's actors use
too (:mod:`sb3_ald.acting_runtimes`), so a user can plug their own:

- ``initial_state(n_envs)``: ``(h, c)``, each ``[1, n_envs, hidden]``, as ``LstmPolicy.predict``;
- ``forward(obs [B, ...], state, episode_start [B] or None)``: the action distribution's flat
  parameters ``[B, P]`` and the next state (an episode start resets its column first);
- ``sample(params, deterministic)``: actions ``[B, *action_shape]`` (Box actions unclipped);
- ``values(obs, state)``: unnormalised values ``[B]`` of observations continuing ``state``;
- ``step(obs, state, episode_start, deterministic)``: what a user calls, with ``predict``'s
  conventions (one observation gives one action, Box actions clipped to the bounds).

Observations are in the policy's layout (images channel-first, as SB3's ``VecTransposeImage`` makes
them; channel-last images are transposed here, as ``predict`` does) and raw, as the env gives them:
where the policy trained behind ``VecNormalize``, the file carries its observation statistics and every
runtime normalises with them first, as ``VecNormalize.normalize_obs`` does (``normalize_obs`` here).
"""

from __future__ import annotations

import json
import math
import time
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol

import numpy as np

__all__ = [
    "FORMAT",
    "ActorRuntime",
    "NumpyActor",
    "OnnxActor",
    "TorchScriptActor",
    "latency_us",
    "load_actor",
]

#: Tag and version of the metadata every exported actor carries (2: hidden layers before the heads;
#: 3: VecNormalize's observation statistics, which a runtime of version 2 would ignore).
FORMAT = {"name": "sb3-ald-actor", "version": 3}
_READS_VERSIONS = (1, 2, 3)

State = tuple[np.ndarray, np.ndarray]  # (h, c), each [1, B, hidden]

# in-place activations after net_arch's hidden layers, by the name the metadata gives
_ACTIVATIONS: dict[str, Any] = {"tanh": np.tanh, "relu": lambda x, out: np.maximum(x, 0.0, out=out)}


class ActorRuntime(Protocol):
    """What acting needs from a model; see the module docstring."""

    def initial_state(self, n_envs: int = 1) -> Any: ...

    def forward(
        self, obs: Any, state: Any, episode_start: np.ndarray | None = None
    ) -> tuple[np.ndarray, Any]: ...

    def sample(self, params: np.ndarray, deterministic: bool = False) -> np.ndarray: ...

    def values(self, obs: Any, state: Any) -> np.ndarray: ...


# ---------------------------------------------------------------------- spaces, as the metadata says
def _obs_batch(spec: dict[str, Any], obs: Any) -> tuple[Any, bool]:
    """Observations with a batch axis, in the policy's layout; and whether a batch was given."""
    if spec["kind"] == "dict":
        parts = {key: _obs_batch(spec["spaces"][key], obs[key]) for key in spec["keys"]}
        batched = {vectorized for _, vectorized in parts.values()}
        if len(batched) != 1:
            raise ValueError("every key of a Dict observation must be batched the same way")
        return {key: part for key, (part, _) in parts.items()}, batched.pop()
    obs = np.asarray(obs)
    shape = tuple(spec["shape"])
    transposed = spec.get("channel_last_shape")
    if transposed is not None and obs.shape[-3:] == tuple(transposed) and obs.shape[-3:] != shape:
        obs = np.moveaxis(obs, -1, -3)  # channel-last, as the env gives it
    if obs.shape == shape:
        return obs[None], False
    if obs.shape[1:] != shape:
        raise ValueError(f"observation must have shape {shape} or [batch, *{shape}], got {obs.shape}")
    return obs, True


def _features(spec: dict[str, Any], obs: Any) -> np.ndarray:
    """[B, F] float32 features, as SB3's preprocessing and a flatten extractor make them."""
    kind = spec["kind"]
    if kind == "dict":
        return np.concatenate([_features(spec["spaces"][key], obs[key]) for key in spec["keys"]], axis=1)
    n = obs.shape[0]
    if kind == "discrete":
        return np.eye(spec["n"], dtype=np.float32)[obs.reshape(n).astype(np.int64)]
    if kind == "multidiscrete":
        codes = obs.reshape(n, -1).astype(np.int64)
        return np.concatenate(
            [np.eye(k, dtype=np.float32)[codes[:, i]] for i, k in enumerate(spec["nvec"])], axis=1
        )
    features = obs.reshape(n, -1).astype(np.float32, copy=False)
    scale = spec.get("scale")
    return features * np.float32(scale) if scale is not None else features


class _ObsNormalizer:
    """VecNormalize's observation normalisation, from the metadata's ``obs_normalization``.

    As ``VecNormalize.normalize_obs``: clip((obs - mean) / sqrt(var + epsilon), -clip_obs, clip_obs) in
    float64, then float32, so the policy sees the very numbers it saw in training. A Dict observation has
    statistics for the keys VecNormalize normalised (``norm_obs_keys``) only.
    """

    def __init__(self, spec: dict[str, Any]) -> None:
        self.clip, epsilon = float(spec["clip_obs"]), float(spec["epsilon"])
        entries = spec["keys"] if "keys" in spec else {None: spec}  # None: an array observation
        self.mean = {key: np.asarray(entry["mean"], np.float64) for key, entry in entries.items()}
        var = {key: np.asarray(entry["var"], np.float64) for key, entry in entries.items()}
        self.std = {key: np.sqrt(value + epsilon) for key, value in var.items()}

    def _normalize(self, obs: Any, key: str | None) -> np.ndarray:
        normalized = (np.asarray(obs) - self.mean[key]) / self.std[key]
        return np.clip(normalized, -self.clip, self.clip).astype(np.float32)

    def __call__(self, obs: Any) -> Any:
        if not isinstance(obs, Mapping):
            return self._normalize(obs, None)
        return {key: self._normalize(part, key) if key in self.mean else part for key, part in obs.items()}


def _env_actions(spec: dict[str, Any], actions: np.ndarray) -> np.ndarray:
    if spec["kind"] == "gaussian":
        return np.clip(actions, np.asarray(spec["low"], np.float32), np.asarray(spec["high"], np.float32))
    return actions


class _Runtime:
    """What all runtimes share: state handling, observation normalisation, sampling, and ``step`` with
    ``predict``'s conventions."""

    meta: dict[str, Any]

    def __init__(self, meta: dict[str, Any], seed: int | None) -> None:
        tag = meta.get("format")
        if (
            not isinstance(tag, dict)
            or tag.get("name") != FORMAT["name"]
            or tag.get("version") not in _READS_VERSIONS
        ):
            raise ValueError(
                f"not an exported sb3-ald actor (format {meta.get('format')!r}, expected {FORMAT})"
            )
        self.meta = meta
        self.hidden_size = int(meta["lstm_hidden_size"])
        self.has_value = bool(meta["has_value"])
        self.observation_spec, self.action_spec = meta["observation"], meta["action"]
        normalization = meta.get("obs_normalization")  # absent: the policy trained on raw observations
        self._obs_normalizer = None if normalization is None else _ObsNormalizer(normalization)
        self.rng = np.random.default_rng(seed)

    def normalize_obs(self, obs: Any) -> Any:
        """Observations as the policy saw them in training: VecNormalize's, where it trained behind one."""
        return obs if self._obs_normalizer is None else self._obs_normalizer(obs)

    def initial_state(self, n_envs: int = 1) -> State:
        zeros = np.zeros((1, n_envs, self.hidden_size), np.float32)
        return zeros, zeros.copy()

    @staticmethod
    def _reset(state: State, episode_start: np.ndarray | None) -> State:
        if episode_start is None:
            return state
        keep = (1.0 - np.asarray(episode_start, np.float32)).reshape(1, -1, 1)
        return state[0] * keep, state[1] * keep

    def sample(self, params: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """Actions [B, *action_shape]; the same distributions as :mod:`sb3_ald.distributions`."""
        spec, rng = self.action_spec, self.rng
        kind = spec["kind"]
        # Gumbel-max: argmax of logits - log(Exp(1)), from float64 draws (float32 rounds one in 2^24 to 0)
        if kind == "categorical":
            if not deterministic:
                params = params - np.log(rng.standard_exponential(params.shape))
            return params.argmax(axis=-1)
        if kind == "multicategorical":
            if not deterministic:
                params = params - np.log(rng.standard_exponential(params.shape))
            cuts = np.cumsum(spec["nvec"])[:-1]
            return np.stack([part.argmax(axis=-1) for part in np.split(params, cuts, axis=-1)], axis=-1)
        if kind == "bernoulli":
            if deterministic:
                return (params > 0).astype(np.float32)
            return (rng.random(params.shape, np.float32) < 1.0 / (1.0 + np.exp(-params))).astype(np.float32)
        mean, log_std = np.split(params, 2, axis=-1)
        if deterministic:
            return mean
        return mean + np.exp(log_std) * rng.standard_normal(mean.shape, np.float32)

    def step(
        self,
        obs: Any,
        state: State | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, State]:
        """Actions for the env and the next state: ``LstmPolicy.predict``'s signature and conventions."""
        obs, vectorized = _obs_batch(self.observation_spec, obs)
        if state is None:
            state = self.initial_state(_batch_size(obs))
        if episode_start is not None and not np.any(episode_start):
            episode_start = None
        params, state = self.forward(obs, state, episode_start)
        actions = _env_actions(self.action_spec, self.sample(params, deterministic))
        return (actions if vectorized else actions[0]), state

    def forward(
        self, obs: Any, state: State, episode_start: np.ndarray | None = None
    ) -> tuple[np.ndarray, State]:
        raise NotImplementedError

    def values(self, obs: Any, state: State) -> np.ndarray:
        raise NotImplementedError

    def _check_value(self) -> None:
        if not self.has_value:
            raise ValueError("this actor was exported without its value head (export it with the value)")


def _batch_size(obs: Any) -> int:
    return len(next(iter(obs.values()))) if isinstance(obs, dict) else len(obs)


# ---------------------------------------------------------------------- numpy
class NumpyActor(_Runtime):
    """The LSTM actor in numpy: an ``.npz`` from ``python -m sb3_ald.export --format numpy``.

    The four gates come from one product with ``[x, h]``, and the three sigmoids and the tanh from
    one ``tanh`` (sigmoid(x) = (1 + tanh(x / 2)) / 2, folded into the weights): at batch 1 the cost
    is the number of numpy calls, not the arithmetic.

    :param path: the exported ``.npz``.
    :param seed: seed of the sampling generator.
    """

    def __init__(self, path: str | Path, seed: int | None = None) -> None:
        with np.load(path, allow_pickle=False) as archive:
            meta = json.loads(str(archive["meta"]))
            arrays = {name: archive[name] for name in archive.files if name != "meta"}
        self._init(meta, arrays, seed)

    @classmethod
    def from_arrays(
        cls, meta: dict[str, Any], arrays: Mapping[str, np.ndarray], seed: int | None = None
    ) -> NumpyActor:
        """An actor from the metadata and a policy's state dict as numpy arrays (what the file holds)."""
        actor = cls.__new__(cls)
        actor._init(meta, arrays, seed)
        return actor

    def _init(self, meta: dict[str, Any], arrays: Mapping[str, np.ndarray], seed: int | None) -> None:
        super().__init__(meta, seed)
        self.load_arrays(arrays)

    def load_arrays(self, arrays: Mapping[str, np.ndarray]) -> None:
        """Take new weights: a policy's state dict entries, as numpy arrays."""
        h = self.hidden_size
        weights = np.concatenate([arrays["lstm.weight_ih_l0"], arrays["lstm.weight_hh_l0"]], axis=1)
        bias = arrays["lstm.bias_ih_l0"] + arrays["lstm.bias_hh_l0"]
        # gates i, f, g, o (torch's order); i, f, o go through sigmoid = (1 + tanh(x / 2)) / 2
        half = np.full(4 * h, 0.5, np.float32)
        half[2 * h : 3 * h] = 1.0
        self._w = np.ascontiguousarray((weights * half[:, None]).T, dtype=np.float32)  # [F + H, 4H]
        self._b = (bias * half).astype(np.float32)
        self._gate_scale, self._gate_shift = half, (half != 1.0) * np.float32(0.5)
        self._head_w = np.ascontiguousarray(arrays["action_net.weight"].T, dtype=np.float32)
        self._head_b = arrays["action_net.bias"].astype(np.float32)
        self._log_std = arrays["log_std"].astype(np.float32) if "log_std" in arrays else None
        self._activation = _ACTIVATIONS.get(self.meta.get("activation"))  # looked up once, not per step
        self._policy_layers = self._hidden_layers(arrays, "pi", "policy_mlp")
        if self.has_value:
            self._value_layers = self._hidden_layers(arrays, "vf", "value_mlp")
            self._value_w = arrays["value_net.linear.weight"].reshape(-1).astype(np.float32)
            self._value_b = float(arrays["value_net.linear.bias"].reshape(()))
            mu, nu = float(arrays["value_net.mu"]), float(arrays["value_net.nu"])
            self._value_mean = mu
            self._value_std = math.sqrt(max(nu - mu * mu, float(self.meta["popart_eps"])))

    def _hidden_layers(
        self, arrays: Mapping[str, np.ndarray], head: str, prefix: str
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        """(weight [in, out], bias) of each of net_arch's hidden layers before `head`, in order.

        The state dict names them ``prefix.<index in the Sequential>.weight``; the activations between
        them hold no weights.
        """
        widths = self.meta.get("head_layers", {}).get(head, [])
        if widths and self._activation is None:
            raise ValueError(
                f"the numpy runtime runs hidden layers with {sorted(_ACTIVATIONS)}, "
                f"not {self.meta.get('activation')!r}"
            )
        found = sorted(
            int(name.split(".")[1])
            for name in arrays
            if name.startswith(prefix + ".") and name.endswith(".weight")
        )
        if len(found) != len(widths):
            raise ValueError(
                f"the metadata names {len(widths)} {head} hidden layers, the weights {len(found)}"
            )
        return [
            (
                np.ascontiguousarray(arrays[f"{prefix}.{i}.weight"].T, dtype=np.float32),
                arrays[f"{prefix}.{i}.bias"].astype(np.float32),
            )
            for i in found
        ]

    def _through(self, hidden: np.ndarray, layers: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
        for weight, bias in layers:
            hidden = hidden @ weight
            hidden += bias
            self._activation(hidden, out=hidden)
        return hidden

    def _lstm(self, obs: Any, state: State) -> State:
        h = self.hidden_size
        features = _features(self.observation_spec, self.normalize_obs(obs))
        gates = np.concatenate((features, state[0][0]), axis=1) @ self._w
        gates += self._b
        np.tanh(gates, out=gates)
        gates *= self._gate_scale
        gates += self._gate_shift
        c = gates[:, h : 2 * h] * state[1][0] + gates[:, :h] * gates[:, 2 * h : 3 * h]
        return (gates[:, 3 * h :] * np.tanh(c))[None], c[None]

    def forward(
        self, obs: Any, state: State, episode_start: np.ndarray | None = None
    ) -> tuple[np.ndarray, State]:
        state = self._lstm(obs, self._reset(state, episode_start))
        params = self._through(state[0][0], self._policy_layers) @ self._head_w
        params += self._head_b
        if self._log_std is not None:
            params = np.concatenate((params, np.broadcast_to(self._log_std, params.shape)), axis=1)
        return params, state

    def values(self, obs: Any, state: State) -> np.ndarray:
        self._check_value()
        hidden = self._through(self._lstm(obs, state)[0][0], self._value_layers)
        return (hidden @ self._value_w + self._value_b) * self._value_std + self._value_mean


# ---------------------------------------------------------------------- ONNX Runtime and TorchScript
class _GraphActor(_Runtime):
    """A runtime over an exported step graph: (obs..., h [B, H], c [B, H]) -> (params, h, c[, value])."""

    def _inputs(self, obs: Any) -> list[np.ndarray]:
        spec, obs = self.observation_spec, self.normalize_obs(obs)
        parts = [obs[key] for key in spec["keys"]] if spec["kind"] == "dict" else [obs]
        return [np.asarray(part, np.float32) for part in parts]

    def _run(self, inputs: list[np.ndarray]) -> list[np.ndarray]:
        raise NotImplementedError

    def forward(
        self, obs: Any, state: State, episode_start: np.ndarray | None = None
    ) -> tuple[np.ndarray, State]:
        h, c = self._reset(state, episode_start)
        out = self._run([*self._inputs(obs), np.asarray(h[0], np.float32), np.asarray(c[0], np.float32)])
        return out[0], (out[1][None], out[2][None])

    def values(self, obs: Any, state: State) -> np.ndarray:
        self._check_value()
        out = self._run(
            [*self._inputs(obs), np.asarray(state[0][0], np.float32), np.asarray(state[1][0], np.float32)]
        )
        return out[3]


class OnnxActor(_GraphActor):
    """The actor's step as an ONNX graph (``--format onnx``), run by onnxruntime (``sb3-ald[deploy]``)."""

    def __init__(self, path: str | Path, seed: int | None = None, providers: list[str] | None = None) -> None:
        try:
            import onnxruntime
        except ImportError as error:
            raise ImportError("OnnxActor needs onnxruntime: pip install 'sb3-ald[deploy]'") from error
        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = 1  # batch-1 steps gain nothing from a thread pool but latency
        self._session = onnxruntime.InferenceSession(
            str(path), options, providers=providers or ["CPUExecutionProvider"]
        )
        meta = json.loads(self._session.get_modelmeta().custom_metadata_map["sb3_ald"])
        super().__init__(meta, seed)
        self._names = [node.name for node in self._session.get_inputs()]

    def _run(self, inputs: list[np.ndarray]) -> list[np.ndarray]:
        return self._session.run(None, dict(zip(self._names, inputs, strict=True)))


class TorchScriptActor(_GraphActor):
    """The actor's step as a ``torch.jit`` module (``--format torchscript``): needs torch, not sb3-ald."""

    def __init__(self, path: str | Path, seed: int | None = None) -> None:
        import torch

        extra = {"sb3_ald.json": ""}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)  # torch.jit's: the format is what was asked
            self._module = torch.jit.load(str(path), map_location="cpu", _extra_files=extra)
        self._torch = torch
        super().__init__(json.loads(extra["sb3_ald.json"]), seed)

    def _run(self, inputs: list[np.ndarray]) -> list[np.ndarray]:
        with self._torch.no_grad():
            return [out.numpy() for out in self._module(*(self._torch.from_numpy(x) for x in inputs))]


_RUNTIMES = {".npz": NumpyActor, ".onnx": OnnxActor, ".pt": TorchScriptActor}


def load_actor(path: str | Path, seed: int | None = None) -> _Runtime:
    """The runtime for an exported actor, by its suffix: ``.npz``, ``.onnx`` or ``.pt``."""
    suffix = Path(path).suffix
    if suffix not in _RUNTIMES:
        raise ValueError(f"path must end in one of {sorted(_RUNTIMES)}, got {str(path)!r}")
    return _RUNTIMES[suffix](path, seed=seed)


def latency_us(runtime: ActorRuntime, obs: Any, n_steps: int = 2000, warmup: int = 200) -> dict[str, float]:
    """p50 / p99 microseconds of one acting step at batch 1 (``forward`` and ``sample``), without the env.

    ``obs`` is one observation with its batch axis of 1, as ``forward`` takes it.
    """
    state = runtime.initial_state(1)
    times = np.empty(n_steps)
    for i in range(warmup + n_steps):
        began = time.perf_counter()
        params, state = runtime.forward(obs, state, None)
        runtime.sample(params)
        if i >= warmup:
            times[i - warmup] = time.perf_counter() - began
    p50, p99 = np.percentile(times * 1e6, [50, 99])
    return {"p50_us": float(p50), "p99_us": float(p99)}
