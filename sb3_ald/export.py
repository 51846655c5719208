"""Export the deployable actor: ``python -m sb3_ald.export MODEL.zip OUT --format numpy|onnx|torchscript``.

The file holds the acting model alone (observation preprocessing, the LSTM, the policy head and,
where the actor has one, its value head, each with its ``net_arch`` hidden layers) with its spaces
and state shapes as JSON metadata, and :mod:`sb3_ald.runtime` runs it without the training code:
``numpy`` as an ``.npz`` that numpy alone reads, ``onnx`` as one step of the actor (obs, h, c ->
params, h', c', value) for onnxruntime, ``torchscript`` as the same step traced by ``torch.jit``.
The model is any saved ALD or VMPO whose acting policy is an LSTM (``LstmPolicy``, or
``AsymmetricPolicy``, whose GTrXL critic stays behind).

A policy trained behind ``VecNormalize`` (rl-zoo3's ``normalize``) saw normalised observations, and
SB3 saves VecNormalize's statistics apart from the model, so export carries them into the file (every
format) and every runtime normalises the env's raw observations with them. ``write_actor`` takes the
VecNormalize (``vec_normalize=model.get_vec_normalize_env()``); the command takes ``--vecnormalize
PATH`` (a ``VecNormalize.save`` file) or, without it, finds rl-zoo3's ``<run>/<env>/vecnormalize.pkl``
beside ``<run>/<env>.zip`` or ``<run>/best_model.zip``. Whether the model needs them it reads from the
model (``normalized_obs``, which ALD and VMPO save) or, for older models, from rl-zoo3's ``config.yml``
beside the statistics; it refuses, naming the file to pass, a model that needs statistics it cannot find.
"""

from __future__ import annotations

import argparse
import ast
import json
import pickle
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
import yaml
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space, is_image_space_channels_first
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.torch_layers import CombinedExtractor, FlattenExtractor
from stable_baselines3.common.vec_env import VecNormalize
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


def obs_normalization(vec_normalize: VecNormalize, space: spaces.Space) -> dict[str, Any] | None:
    """VecNormalize's observation statistics as the metadata carries them, for a policy observing `space`;
    None where VecNormalize leaves observations raw (``norm_obs=False``). Reward statistics play no part
    in acting."""
    if not vec_normalize.norm_obs:
        return None
    rms = vec_normalize.obs_rms
    if isinstance(rms, dict) != isinstance(space, spaces.Dict):
        raise ValueError(
            f"vec_normalize has statistics for {'a Dict' if isinstance(rms, dict) else 'an array'} "
            f"observation, the policy observes {space}"
        )
    clip, epsilon = float(vec_normalize.clip_obs), float(vec_normalize.epsilon)
    spec: dict[str, Any] = {"clip_obs": clip, "epsilon": epsilon}
    if isinstance(rms, dict):
        keys = vec_normalize.norm_obs_keys or []
        spec["keys"] = {key: _statistics(rms[key], space.spaces.get(key), f"key {key!r}") for key in keys}
    else:
        spec.update(_statistics(rms, space, "observation"))
    return spec


def _statistics(rms: RunningMeanStd, space: spaces.Space | None, what: str) -> dict[str, list]:
    mean, var = np.asarray(rms.mean, np.float64), np.asarray(rms.var, np.float64)
    shape = getattr(space, "shape", None)
    if mean.shape != shape or var.shape != shape:
        raise ValueError(
            f"vec_normalize's statistics of the {what} have shape {mean.shape}, the policy's space for it "
            f"is {space}"
        )
    return {"mean": mean.tolist(), "var": var.tolist()}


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
    policy: RecurrentSequencePolicy,
    out: str | Path,
    fmt: str,
    with_value: bool | None = None,
    *,
    vec_normalize: VecNormalize | None = None,
) -> Path:
    """Write the actor of `policy` in `fmt` to `out` (the format's suffix is added if missing).

    :param vec_normalize: the VecNormalize the policy trained behind (``model.get_vec_normalize_env()``,
        or :func:`load_vec_normalize` of a saved one). SB3 keeps its statistics out of the model, and a
        policy trained on normalised observations acts badly on raw ones: with it, the file carries the
        observation statistics and the runtimes normalise as it did.
    """
    if fmt not in FORMATS:
        raise ValueError(f"fmt must be one of {sorted(FORMATS)}, got {fmt!r}")
    with_value = has_value_head(policy) if with_value is None else with_value
    meta = actor_metadata(policy, with_value)
    if vec_normalize is not None:
        normalization = obs_normalization(vec_normalize, policy.observation_space)
        if normalization is not None:
            meta["obs_normalization"] = normalization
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


def _load_model(model_path: str | Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """The saved model's data and parameters."""
    data, params, _ = load_from_zip_file(model_path, device="cpu")
    if data is None or "policy" not in params:
        raise ValueError(f"{model_path} is not a saved SB3 model with a policy")
    return data, params


def _policy(data: dict[str, Any], params: dict[str, Any]) -> RecurrentSequencePolicy:
    policy = data["policy_class"](
        data["observation_space"], data["action_space"], lambda _: 0.0, **data.get("policy_kwargs", {})
    )
    policy.load_state_dict(params["policy"])
    return policy


def load_policy(model_path: str | Path) -> RecurrentSequencePolicy:
    """The acting policy (``model.policy``) of a saved ALD or VMPO, without its envs or learner."""
    return _policy(*_load_model(model_path))


# ---------------------------------------------------------------------- VecNormalize's statistics
def load_vec_normalize(path: str | Path) -> VecNormalize:
    """A saved VecNormalize (``VecNormalize.save``, rl-zoo3's ``vecnormalize.pkl``) without its env:
    export reads its statistics only."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"--vecnormalize {path}: no such file (rl-zoo3 saves <run>/<env>/vecnormalize.pkl)")
    with path.open("rb") as file:
        loaded = pickle.load(file)  # as VecNormalize.load reads it
    if not isinstance(loaded, VecNormalize):
        raise ValueError(f"--vecnormalize {path} holds a {type(loaded).__name__}, not a saved VecNormalize")
    return loaded


def zoo_params_dir(model_path: Path) -> Path | None:
    """Where rl-zoo3 keeps a run's ``config.yml`` and ``vecnormalize.pkl``: ``<run>/<env>/`` beside
    ``<run>/<env>.zip``, and the one such folder beside ``<run>/best_model.zip``; None if none."""
    named = model_path.with_suffix("")
    if named.is_dir():
        return named
    found = [config.parent for config in model_path.parent.glob("*/config.yml")]
    return found[0] if len(found) == 1 else None


class _ZooConfigLoader(yaml.SafeLoader):
    """Reads rl-zoo3's ``config.yml`` (a dumped OrderedDict) as plain data, constructing no Python object."""


def _python_tag(loader: yaml.SafeLoader, suffix: str, node: yaml.Node) -> Any:
    if isinstance(node, yaml.MappingNode):
        return loader.construct_mapping(node, deep=True)
    if isinstance(node, yaml.ScalarNode):
        return loader.construct_scalar(node)
    items = loader.construct_sequence(node, deep=True)
    return dict(items[0]) if suffix == "object/apply:collections.OrderedDict" else items


_ZooConfigLoader.add_multi_constructor("tag:yaml.org,2002:python/", _python_tag)


def _literal(source: str) -> Any:
    """A Python literal, or a ``dict(...)`` call of literals (rl-zoo3 evaluates both), read, not run."""
    tree = ast.parse(source, mode="eval").body
    is_dict_call = isinstance(tree, ast.Call) and isinstance(tree.func, ast.Name) and tree.func.id == "dict"
    if is_dict_call and not tree.args:
        return {keyword.arg: ast.literal_eval(keyword.value) for keyword in tree.keywords}
    return ast.literal_eval(tree)


def zoo_normalizes_obs(config: Path) -> bool:
    """Whether rl-zoo3's ``config.yml`` normalises observations: its ``normalize`` is a bool or a dict of
    VecNormalize's arguments (``norm_obs`` defaults to True), either maybe as Python source."""
    with config.open() as file:
        hyperparams = yaml.load(file, Loader=_ZooConfigLoader)
    value = hyperparams.get("normalize", False) if isinstance(hyperparams, dict) else False
    try:
        value = _literal(value) if isinstance(value, str) else value
    except (ValueError, SyntaxError) as error:
        raise ValueError(f"{config}: normalize must be a bool or a dict, got {value!r}") from error
    return bool(value.get("norm_obs", True)) if isinstance(value, dict) else bool(value)


def trained_on_normalized_obs(model_path: Path, data: dict[str, Any]) -> bool | None:
    """Whether the model's policy saw VecNormalize's observations: what the model saved
    (``normalized_obs``), else what rl-zoo3's ``config.yml`` for its run says; None where neither says."""
    if data.get("normalized_obs") is not None:
        return bool(data["normalized_obs"])
    params_dir = zoo_params_dir(model_path)
    config = None if params_dir is None else params_dir / "config.yml"
    return zoo_normalizes_obs(config) if config is not None and config.is_file() else None


def find_vec_normalize(
    model_path: Path, data: dict[str, Any], given: Path | None = None
) -> tuple[VecNormalize, Path] | None:
    """The VecNormalize (and its file) whose statistics the model's actor needs: `given`, else rl-zoo3's
    beside the model; None for a model trained on raw observations.

    :raises ValueError: naming the file to pass, where the model needs statistics that are not there.
    """
    normalized = trained_on_normalized_obs(model_path, data)
    if normalized is False:
        if given is not None and load_vec_normalize(given).norm_obs:
            raise ValueError(f"{model_path} was trained on raw observations: drop --vecnormalize {given}")
        return None
    expected = (zoo_params_dir(model_path) or model_path.with_suffix("")) / "vecnormalize.pkl"
    path = given if given is not None else expected if expected.is_file() else None
    if path is None:
        if normalized:
            raise ValueError(
                f"{model_path} was trained on VecNormalize's observations, and its statistics are not where "
                f"rl-zoo3 saves them: pass them with --vecnormalize {expected}"
            )
        warnings.warn(
            f"{model_path} does not say whether it trained on VecNormalize's observations (it predates "
            "normalized_obs and has no rl-zoo3 config.yml beside it): exporting it for raw observations; "
            "pass --vecnormalize PATH if it did",
            stacklevel=2,
        )
        return None
    vec_normalize = load_vec_normalize(path)
    if normalized and not vec_normalize.norm_obs:
        raise ValueError(
            f"--vecnormalize {path} leaves observations raw (norm_obs=False), but {model_path} was trained "
            "on normalised ones: pass the run's vecnormalize.pkl"
        )
    return vec_normalize, path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sb3_ald.export", description=__doc__.splitlines()[0])
    parser.add_argument("model", help="a saved ALD or VMPO (.zip)")
    parser.add_argument("out", help="where to write the actor; the format's suffix is added if missing")
    parser.add_argument("--format", choices=sorted(FORMATS), default="numpy")
    parser.add_argument("--no-value", action="store_true", help="leave the value head out")
    parser.add_argument(
        "--vecnormalize",
        type=Path,
        metavar="PATH",
        help="the VecNormalize statistics the model trained with (VecNormalize.save, rl-zoo3's "
        "vecnormalize.pkl); by default rl-zoo3's <run>/<env>/vecnormalize.pkl beside the model",
    )
    parser.add_argument(
        "--check-latency",
        type=float,
        metavar="US",
        help="load the written actor, measure its p99 step latency at batch 1 and fail above US microseconds",
    )
    args = parser.parse_args(argv)
    data, params = _load_model(args.model)
    try:
        found = find_vec_normalize(Path(args.model), data, args.vecnormalize)
    except ValueError as error:
        parser.error(str(error))
    policy = _policy(data, params)
    path = write_actor(
        policy,
        args.out,
        args.format,
        with_value=False if args.no_value else None,
        vec_normalize=None if found is None else found[0],
    )
    print(f"wrote {path} ({args.format}, {path.stat().st_size / 1e3:.1f} kB)")
    if found is not None:
        print(f"it normalises observations with the statistics of {found[1]}")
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
