"""The presets: rl-zoo3 hyperparameter files shipped inside the package, readable from Python too.

``sb3_ald/presets/<name>.yml`` holds the paper's settings (appendix A) and ``<name>_cpu.yml`` what
two CPU cores train in minutes, one entry per env plus a ``default:`` entry for any other env, as
rl-zoo3's own files. The repository's ``experiments/<name>.yml`` are links to them. rl-zoo3 reads
them with ``-conf``; :func:`load_preset` and ``ALD.from_preset`` / ``VMPO.from_preset`` read the
same entries, so a preset means the same thing from the command line and from Python.
"""

from __future__ import annotations

import ast
from pathlib import Path
from typing import Any

import yaml
from stable_baselines3.common.utils import LinearSchedule

PRESETS = Path(__file__).resolve().parent / "presets"
PRESET_KINDS = ("cpu", "paper")

# rl-zoo3 keys that set up the env or the run, not the algorithm's constructor
_RUN_KEYS = ("n_timesteps", "env_wrapper", "normalize", "frame_stack", "callback", "vec_env_wrapper")
# the keys whose "lin_<start>" rl-zoo3 reads as a linear decay from <start> to 0 over the run
_SCHEDULE_KEYS = ("learning_rate", "clip_range", "clip_range_vf", "delta_std")


def preset_file(name: str, preset: str) -> Path:
    """The yaml file of a family (``ald``, ``vmpo``, ``vmpo_gtrxl``, ``asymmetric``) for a preset kind."""
    if preset not in PRESET_KINDS:
        raise ValueError(f"preset must be one of {PRESET_KINDS}, got {preset!r}")
    path = PRESETS / f"{name}{'_cpu' if preset == 'cpu' else ''}.yml"
    if not path.is_file():
        families = sorted({p.stem.removesuffix("_cpu") for p in PRESETS.glob("*.yml")})
        raise ValueError(f"no preset family {name!r}; the families are {families}")
    return path


def load_preset(name: str, preset: str, env_id: str) -> dict[str, Any]:
    """The hyperparameters of ``env_id``'s entry (else the ``default:`` entry), as rl-zoo3 reads them."""
    entries = yaml.safe_load(preset_file(name, preset).read_text())
    entry = entries.get(env_id, entries.get("default"))
    if entry is None:
        raise ValueError(f"{preset_file(name, preset)} has no entry for {env_id!r} and no default entry")
    return dict(entry)


def linear_schedules(hyperparams: dict[str, Any]) -> dict[str, Any]:
    """The entry with each ``"lin_<start>"`` as SB3's ``LinearSchedule`` to 0, as rl-zoo3 reads it."""
    read = dict(hyperparams)
    for key in _SCHEDULE_KEYS:
        value = read.get(key)
        if isinstance(value, str):
            read[key] = LinearSchedule(_linear_start(key, value), 0.0, 1.0)
    return read


def _linear_start(key: str, value: str) -> float:
    kind, _, start = value.partition("_")
    try:
        if kind == "lin":
            return float(start)
    except ValueError:
        pass
    raise ValueError(f"{key} must be a number or 'lin_<start>' (rl-zoo3's schedule), got {value!r}")


def constructor_kwargs(hyperparams: dict[str, Any]) -> dict[str, Any]:
    """The entry's algorithm arguments: rl-zoo3's run keys (``n_timesteps``, wrappers) left out, its
    ``lin_`` schedules read as rl-zoo3 reads them."""
    kwargs = {key: value for key, value in linear_schedules(hyperparams).items() if key not in _RUN_KEYS}
    for key in ("policy_kwargs", "learner_policy_kwargs"):
        if isinstance(kwargs.get(key), str):
            raise ValueError(
                f"{key} is a string in this entry; from Python, presets take dicts (rl-zoo3 evaluates it)"
            )
    return kwargs


def wrapper_class(hyperparams: dict[str, Any]) -> Any:
    """The entry's ``env_wrapper`` as a class (rl-zoo3's reading of it), or None."""
    if "env_wrapper" not in hyperparams:
        return None
    try:
        from rl_zoo3.utils import get_wrapper_class
    except ImportError as error:
        raise ImportError("this preset wraps its env through rl-zoo3: pip install 'sb3-ald[zoo]'") from error
    return get_wrapper_class(hyperparams)


def normalize_kwargs(hyperparams: dict[str, Any]) -> dict[str, Any] | None:
    """VecNormalize's arguments from the entry's ``normalize`` (a bool or a dict, maybe as a string, as
    rl-zoo3 reads it), with the entry's gamma; None when the entry does not normalise."""
    value = hyperparams.get("normalize", False)
    if isinstance(value, str):
        value = ast.literal_eval(value)
    if not value:
        return None
    kwargs = {} if value is True else dict(value)
    if "gamma" in hyperparams:
        kwargs.setdefault("gamma", hyperparams["gamma"])
    return kwargs
