"""Export the deployable actor: ``python -m sb3_ald.export MODEL.zip OUT --format numpy|onnx|torchscript``.

The file holds the acting model alone (observation preprocessing, the LSTM, the policy head and,
where the actor has one, its value head, each with its ``net_arch`` hidden layers) with its spaces
and state shapes as JSON metadata, and :mod:`sb3_ald.runtime` runs it without the training code:
``numpy`` as an ``.npz`` that numpy alone reads, ``onnx`` as one step of the actor (obs, h, c ->
params, h', c', value) for onnxruntime, ``torchscript`` as the same step traced by ``torch.jit``.
The model is any saved ALD or VMPO whose acting policy is an LSTM (``LstmPolicy``, or
``AsymmetricPolicy``, whose GTrXL critic stays behind).
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space, is_image_space_channels_first
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.torch_layers import CombinedExtractor, FlattenExtractor
from torch import nn

from sb3_ald.distributions import Bernoulli, Categorical, DiagGaussian, MultiCategorical
from sb3_ald.policies import AsymmetricPolicy, LstmPolicy, RecurrentSequencePolicy, head_layers
from sb3_ald.runtime import FORMAT, latency_us, load_actor

FORMATS = {"numpy": ".npz", "onnx": ".onnx", "torchscript": ".pt"}


def _observation_spec(space: spaces.Space, normalize_images: bool) -> dict[str, Any]:
    if isinstance(space, spaces.Dict):
        return {
            "kind": "dict",
            "keys": list(space.spaces),  # the order CombinedExtractor concatenates in
            "spaces": {key: _observation_spec(sub, normalize_images) for key, sub in space.spaces.items()},
        }
    if isinstance(space, spaces.Discrete):
        return {"kind": "discrete", "shape": [], "n": int(space.n)}
    if isinstance(space, spaces.MultiDiscrete):
        return {"kind": "multidiscrete", "shape": list(space.shape), "nvec": [int(n) for n in space.nvec]}
    if isinstance(space, spaces.MultiBinary):
        return {"kind": "multibinary", "shape": list(space.shape)}
    assert isinstance(space, spaces.Box)
    spec: dict[str, Any] = {"kind": "box", "shape": list(space.shape)}
    if is_image_space(space):
        if normalize_images:
            spec["scale"] = 1.0 / 255.0
        if is_image_space_channels_first(space):
            spec["channel_last_shape"] = [*space.shape[1:], space.shape[0]]
    return spec


def _action_spec(policy: RecurrentSequencePolicy) -> dict[str, Any]:
    dist = policy.action_dist
    if isinstance(dist, Categorical):
        return {"kind": "categorical", "n": dist.n}
    if isinstance(dist, MultiCategorical):
        return {"kind": "multicategorical", "nvec": list(dist.nvec)}
    if isinstance(dist, Bernoulli):
        return {"kind": "bernoulli", "n": dist.n}
    assert isinstance(dist, DiagGaussian)
    space = policy.action_space
    return {"kind": "gaussian", "d": dist.d, "low": space.low.tolist(), "high": space.high.tolist()}


def _check_exportable(policy: RecurrentSequencePolicy) -> None:
    if not isinstance(policy, LstmPolicy):
        raise ValueError(
            f"only an LSTM actor exports (LstmPolicy, AsymmetricPolicy), got {type(policy).__name__}: "
            "export the ALD model, whose policy is the distilled LSTM actor"
        )


def has_value_head(policy: RecurrentSequencePolicy) -> bool:
    """Whether the actor's value comes from its own LSTM (not the Asymmetric policy's GTrXL critic)."""
    return not isinstance(policy, AsymmetricPolicy)


def actor_metadata(policy: RecurrentSequencePolicy, with_value: bool = True) -> dict[str, Any]:
    """What a runtime needs besides the weights: spaces, sizes, and the PopArt epsilon."""
    _check_exportable(policy)
    if with_value and not has_value_head(policy):
        raise ValueError(
            f"{type(policy).__name__}'s value comes from its critic: export it without the value"
        )
    return {
        "format": FORMAT,
        "policy": type(policy).__name__,
        "observation": _observation_spec(policy.observation_space, policy.normalize_images),
        "action": _action_spec(policy),
        "lstm_hidden_size": policy.lstm_hidden_size,
        # the recurrent state, as LstmPolicy.predict carries it: (h, c), each [1, n_envs, hidden]
        "state": {"names": ["h", "c"], "shape": [1, "n_envs", policy.lstm_hidden_size]},
        "n_params": policy.action_dist.n_params,
        "has_value": with_value,
        "popart_eps": policy.value_net.eps,
        # hidden layers between the LSTM and each head (net_arch), each followed by `activation`
        "head_layers": head_layers(policy.net_arch),
        "activation": NUMPY_ACTIVATIONS.get(policy.activation_fn),
    }


#: The activations after net_arch's hidden layers that the numpy runtime knows, by the name it reads.
NUMPY_ACTIVATIONS: dict[type[nn.Module], str] = {nn.Tanh: "tanh", nn.ReLU: "relu"}


def _mlp_names(mlp: nn.Sequential | None, prefix: str) -> list[str]:
    if mlp is None:
        return []
    linear = [i for i, layer in enumerate(mlp) if isinstance(layer, nn.Linear)]
    return [f"{prefix}.{i}.{name}" for i in linear for name in ("weight", "bias")]


def numpy_supports(policy: RecurrentSequencePolicy) -> str | None:
    """None if the numpy runtime can run this actor, else why not."""
    if not isinstance(policy, LstmPolicy):
        return f"{type(policy).__name__} is not an LSTM actor"
    has_layers = policy.policy_mlp is not None or policy.value_mlp is not None
    if has_layers and policy.activation_fn not in NUMPY_ACTIVATIONS:
        return (
            f"the numpy runtime runs net_arch's hidden layers with {sorted(NUMPY_ACTIVATIONS.values())} "
            f"only, not {policy.activation_fn.__name__} (use --format onnx or torchscript)"
        )
    extractor = policy.features_extractor
    if type(extractor) is FlattenExtractor:
        return None
    if type(extractor) is CombinedExtractor and all(
        isinstance(sub, nn.Flatten) for sub in extractor.extractors.values()
    ):
        return None
    return (
        f"the numpy runtime runs flatten features extractors only, not {type(extractor).__name__} "
        "(use --format onnx or torchscript)"
    )


def numpy_arrays(policy: RecurrentSequencePolicy, with_value: bool = True) -> dict[str, np.ndarray]:
    """The actor's weights, by state-dict name, as float32 numpy arrays."""
    names = ["lstm.weight_ih_l0", "lstm.weight_hh_l0", "lstm.bias_ih_l0", "lstm.bias_hh_l0"]
    names += _mlp_names(policy.policy_mlp, "policy_mlp")
    names += ["action_net.weight", "action_net.bias"] + (["log_std"] if policy.log_std is not None else [])
    if with_value:
        names += _mlp_names(policy.value_mlp, "value_mlp")
        names += ["value_net.linear.weight", "value_net.linear.bias", "value_net.mu", "value_net.nu"]
    state = policy.state_dict()
    return {name: state[name].detach().cpu().numpy().astype(np.float32) for name in names}


class ActorStep(nn.Module):
    """One acting step of an LSTM actor as a graph: (obs..., h [B, H], c [B, H]) -> (params, h', c'[, value]).

    Observation parts come as float32 (integers are exact in it) in the policy's layout; the
    preprocessing SB3 does (one-hot, image scaling) is part of the graph.
    """

    def __init__(self, policy: LstmPolicy, with_value: bool) -> None:
        super().__init__()
        self.policy, self.with_value = policy, with_value
        space = policy.observation_space
        self.keys = list(space.spaces) if isinstance(space, spaces.Dict) else None

    def forward(self, *inputs: th.Tensor) -> tuple[th.Tensor, ...]:
        *parts, h, c = inputs
        obs: Any = dict(zip(self.keys, parts, strict=True)) if self.keys is not None else parts[0]
        params, (h, c) = self.policy.act(obs, None, (h[None], c[None]))
        if not self.with_value:
            return params, h[0], c[0]
        value = self.policy.value_net.unnormalise(self.policy.value_head(h[0]))
        return params, h[0], c[0], value


def example_observation(space: spaces.Space) -> Any:
    """One observation of the space with a batch axis of 1 (a dict of those for a Dict space)."""
    if isinstance(space, spaces.Dict):
        return {key: example_observation(sub) for key, sub in space.spaces.items()}
    return np.asarray(space.sample())[None]


def _example_inputs(policy: LstmPolicy) -> tuple[list[str], tuple[th.Tensor, ...]]:
    obs = example_observation(policy.observation_space)
    named = [(f"obs.{key}", part) for key, part in obs.items()] if isinstance(obs, dict) else [("obs", obs)]
    zeros = th.zeros(1, policy.lstm_hidden_size)
    parts = [th.as_tensor(part.astype(np.float32)) for _, part in named]
    return [name for name, _ in named] + ["h", "c"], (*parts, zeros, zeros.clone())


def write_actor(
    policy: RecurrentSequencePolicy, out: str | Path, fmt: str, with_value: bool | None = None
) -> Path:
    """Write the actor of `policy` in `fmt` to `out` (the format's suffix is added if missing)."""
    if fmt not in FORMATS:
        raise ValueError(f"fmt must be one of {sorted(FORMATS)}, got {fmt!r}")
    with_value = has_value_head(policy) if with_value is None else with_value
    meta = actor_metadata(policy, with_value)
    path = Path(out)
    if path.suffix != FORMATS[fmt]:
        path = path.with_name(path.name + FORMATS[fmt])
    path.parent.mkdir(parents=True, exist_ok=True)
    policy = policy.cpu()
    if fmt == "numpy":
        why = numpy_supports(policy)
        if why is not None:
            raise ValueError(why)
        np.savez(path, meta=np.array(json.dumps(meta)), **numpy_arrays(policy, with_value))
        return path
    step = ActorStep(policy, with_value).eval()  # type: ignore[arg-type]
    names, inputs = _example_inputs(policy)  # type: ignore[arg-type]
    with th.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the legacy exporter's deprecation; it needs no onnxscript
        if fmt == "torchscript":
            th.jit.save(
                th.jit.trace(step, inputs), str(path), _extra_files={"sb3_ald.json": json.dumps(meta)}
            )
            return path
        _write_onnx(step, inputs, names, meta, path)
    return path


def _write_onnx(
    step: ActorStep, inputs: tuple[th.Tensor, ...], names: list[str], meta: dict, path: Path
) -> None:
    try:
        import onnx
    except ImportError as error:
        raise ImportError(
            "--format onnx needs onnx and onnxruntime: pip install 'sb3-ald[deploy]'"
        ) from error
    outputs = ["params", "h_out", "c_out"] + (["value"] if meta["has_value"] else [])
    th.onnx.export(
        step,
        inputs,
        str(path),
        input_names=names,
        output_names=outputs,
        dynamic_axes={name: {0: "batch"} for name in names + outputs},
        dynamo=False,
    )
    model = onnx.load(str(path))
    entry = model.metadata_props.add()
    entry.key, entry.value = "sb3_ald", json.dumps(meta)
    onnx.save(model, str(path))


def load_policy(model_path: str | Path) -> RecurrentSequencePolicy:
    """The acting policy (``model.policy``) of a saved ALD or VMPO, without its envs or learner."""
    data, params, _ = load_from_zip_file(model_path, device="cpu")
    if data is None or "policy" not in params:
        raise ValueError(f"{model_path} is not a saved SB3 model with a policy")
    policy = data["policy_class"](
        data["observation_space"], data["action_space"], lambda _: 0.0, **data.get("policy_kwargs", {})
    )
    policy.load_state_dict(params["policy"])
    return policy


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sb3_ald.export", description=__doc__.splitlines()[0])
    parser.add_argument("model", help="a saved ALD or VMPO (.zip)")
    parser.add_argument("out", help="where to write the actor; the format's suffix is added if missing")
    parser.add_argument("--format", choices=sorted(FORMATS), default="numpy")
    parser.add_argument("--no-value", action="store_true", help="leave the value head out")
    parser.add_argument(
        "--check-latency",
        type=float,
        metavar="US",
        help="load the written actor, measure its p99 step latency at batch 1 and fail above US microseconds",
    )
    args = parser.parse_args(argv)
    policy = load_policy(args.model)
    path = write_actor(policy, args.out, args.format, with_value=False if args.no_value else None)
    print(f"wrote {path} ({args.format}, {path.stat().st_size / 1e3:.1f} kB)")
    if args.check_latency is not None:
        measured = latency_us(load_actor(path), example_observation(policy.observation_space))
        print(f"step latency at batch 1: p50 {measured['p50_us']:.1f} us, p99 {measured['p99_us']:.1f} us")
        if measured["p99_us"] > args.check_latency:
            print(
                f"p99 {measured['p99_us']:.1f} us is over the budget of {args.check_latency:g} us",
                file=sys.stderr,
            )
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
