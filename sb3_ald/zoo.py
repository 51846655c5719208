"""rl-zoo3's trainer, enjoy and video recorder, with ``ald`` and ``vmpo`` in its algorithm table.

rl-zoo3 cannot register an algorithm through ``--gym-packages``, so these entry points add ours to
its table before handing over to it. Without ``-conf``, ``--algo ald`` / ``--algo vmpo`` read the
paper's settings from the package's preset ``sb3_ald/presets/<algo>.yml`` (``experiments/<algo>.yml``
in the repository), or its ``default:`` entry for any other env.

rl-zoo3 divides ``--eval-freq`` and ``--save-freq`` by ``n_envs`` because a VecEnv's callbacks run
once per ``n_envs`` env steps; with an actor pool (``actors`` other than ``"vecenv"``) they run once per
env step, so for those runs the frequencies are left in env steps.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any

try:
    import rl_zoo3.exp_manager
    import rl_zoo3.utils
except ImportError as error:  # an extra: the base install is the user's package list
    raise ImportError(
        "the rl-zoo3 commands (python -m sb3_ald.train / enjoy / record_video) need rl-zoo3: "
        "pip install 'sb3-ald[zoo]'"
    ) from error

import sb3_ald  # noqa: F401  (registers the environments)
from sb3_ald.ald import ALD
from sb3_ald.appo import APPO
from sb3_ald.preset import PRESETS
from sb3_ald.registry import register_envs
from sb3_ald.vmpo import VMPO

EXPERIMENTS = PRESETS
#: the preset each --algo reads without -conf (the paper's for V-MPO; PPO has CPU entries only)
DEFAULT_CONFIGS = {
    "ald": "ald.yml",
    "vmpo": "vmpo.yml",
    "appo": "vmpo_ppo_cpu.yml",
    "ald_ppo": "ald_ppo_cpu.yml",
}


def register_algorithms() -> None:
    rl_zoo3.utils.ALGOS.update(ald=ALD, vmpo=VMPO, appo=APPO, ald_ppo=ALD)
    _register_samplers()
    _callback_frequencies_in_env_steps_with_a_pool()


def _register_samplers() -> None:
    """``-optimize`` for ald and vmpo: our Optuna samplers in rl-zoo3's tables (optuna comes with rl-zoo3)."""
    import rl_zoo3.hyperparams_opt as opt

    from sb3_ald.zoo_samplers import (
        convert_ald_params,
        convert_vmpo_params,
        sample_ald_params,
        sample_ald_ppo_params,
        sample_appo_params,
        sample_vmpo_params,
    )

    opt.HYPERPARAMS_SAMPLER.update(
        ald=sample_ald_params, vmpo=sample_vmpo_params, appo=sample_appo_params, ald_ppo=sample_ald_ppo_params
    )
    opt.HYPERPARAMS_CONVERTER.update(
        ald=convert_ald_params, vmpo=convert_vmpo_params, appo=convert_vmpo_params, ald_ppo=convert_ald_params
    )


def _callback_frequencies_in_env_steps_with_a_pool() -> None:
    manager = rl_zoo3.exp_manager.ExperimentManager
    if getattr(manager, "_sb3_ald_pool_aware", False):
        return
    preprocess, create_callbacks = manager._preprocess_hyperparams, manager.create_callbacks

    def _preprocess_hyperparams(self: Any, hyperparams: dict[str, Any]) -> Any:
        self._sb3_ald_pool = hyperparams.get("actors", "vecenv") != "vecenv"
        return preprocess(self, hyperparams)

    def _create_callbacks(self: Any) -> None:
        n_envs = self.n_envs
        if getattr(self, "_sb3_ald_pool", False):
            self.n_envs = 1  # what create_callbacks divides the frequencies by
        try:
            create_callbacks(self)
        finally:
            self.n_envs = n_envs

    manager._preprocess_hyperparams = _preprocess_hyperparams
    manager.create_callbacks = _create_callbacks
    manager._sb3_ald_pool_aware = True


def _with_default_config(argv: list[str]) -> list[str]:
    if any(a in ("-conf", "--conf-file") for a in argv) or "--algo" not in argv:
        return argv
    algo = argv[argv.index("--algo") + 1] if argv.index("--algo") + 1 < len(argv) else ""
    config = EXPERIMENTS / DEFAULT_CONFIGS.get(algo, "")
    return [*argv, "-conf", str(config)] if algo in DEFAULT_CONFIGS and config.is_file() else argv


def _register_env_package(argv: list[str]) -> None:
    """rl-zoo3's NoVel ids, popgym's and MiniGrid's exist once their package is imported: import it for
    ``--env``, as ``--gym-packages`` would (which rl-zoo3's video recorder lacks), naming the extra if it
    is missing."""
    if "--env" not in argv or argv.index("--env") + 1 == len(argv):
        return
    register_envs(argv[argv.index("--env") + 1])


def run(entry: Callable[[], None], argv: list[str] | None = None, default_config: bool = False) -> None:
    """Run an rl-zoo3 command line entry point with our algorithms registered."""
    register_algorithms()
    argv = sys.argv[1:] if argv is None else argv
    _register_env_package(argv)
    saved, sys.argv = sys.argv, [sys.argv[0], *(_with_default_config(argv) if default_config else argv)]
    try:
        entry()
    finally:
        sys.argv = saved
