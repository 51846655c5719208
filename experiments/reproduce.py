"""Reproduce the paper's figures: ALD against the LSTM, GTrXL and Asymm. AC baselines, and its ablations.

    python experiments/reproduce.py --figure 5          # I-Maze 15: the four methods, value distillation
    python experiments/reproduce.py --figure all        # figures 4, 5, 6 and 3, one after the other
    python experiments/reproduce.py --env IMaze-9-v0 --algos ald vmpo-lstm --seeds 3 --preset cpu

Figures (CPU preset, three seeds; ``--seeds`` and ``--steps`` change that):

- ``4`` (and figure 1's table): I-Maze 9, the four methods until 0.9 success;
- ``5``: I-Maze 15, the four methods until 0.9 success, and ALD's value distillation
  ``distill_value_coef`` in {0, 0.1, 1};
- ``6``: Meta-Fetch 4, the four methods at a fixed budget (``FIXED_BUDGET`` env steps), mean return and
  success (at least one full fetch sequence);
- ``3``: distillation ablations on I-Maze 15: DpRL in {1, 2, 5, 10}, and HOGWILD! (N_D in {1, 2, 4}
  distill threads) at equal DpRL 5;
- ``lag`` (not in ``all``): why ALD's actor needs more env steps than the GTrXL, on I-Maze 9: the
  learner-side KL coefficient, the replay size, K_A, the actor's size, the distill batch, the actor's
  learning rate, an importance-weighted E-step, and two learner epochs per batch (ALD's and the GTrXL's).

Runs go one after the other, so wall-clock times are comparable, into ``experiments/results/<env>/`` (or
``<env>-<actors>`` with an actor pool; ``--out`` moves that root): one CSV per run (env steps, wall
seconds, mean return and success rate over the last 100 episodes, after every rollout) and one JSON with
its result and the settings it ran with. A rerun skips every run whose JSON holds the same settings, so
an interrupted figure resumes (``--fresh`` reruns all). Each figure then writes its tables and plots from
the runs on disk: ``table.md`` (env steps and wall-clock to the threshold, actor SPS and learner idle per
method: the paper's figure 1 table), ``comparison.png`` (success against env steps and wall-clock, mean
and range over seeds), ``seeds.png`` (one line per seed), one ``<ablation>.md``/``.png`` per ablation, and
``summary.json`` (every run in the folder).

With ``--env`` instead of ``--figure``, the methods of ``--algos`` run on that env into ``--out`` (default
``experiments/results/<env>[-<actors>]``). ``--actors processes`` (or ``ray``) runs every method on the
actor pool: ``--n-actors`` actor processes at batch 1, each with its own env and actor copy, as in the
paper. ``--time-limit`` stops a run that has not reached the threshold after that many seconds.

Presets: ``paper`` runs each method's ``experiments/<file>.yml`` (appendix A: 30 actor processes at
batch 1, batch 64, lr 1e-4, GTrXL d 256, N_D 8), ``cpu`` its ``<file>_cpu.yml``, what two cores train
in minutes (32 envs stepped in-process, batch 32, lr 1e-3, GTrXL d 64), with one torch thread per op
(threads contend on two cores otherwise). ``--actors`` overrides the files' choice of actors,
``--target-dprl`` and ``--set KEY=VALUE`` their hyperparameters.
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import sys
import time
from dataclasses import dataclass, field
from datetime import date
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
import yaml
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

import sb3_ald  # noqa: F401
from envs.bench import machine
from sb3_ald.actor_pool import ACTOR_KINDS, start_method_server
from sb3_ald.ald import ALD
from sb3_ald.preset import load_preset
from sb3_ald.vmpo import VMPO

LABELS = {"ald": "ALD", "vmpo-lstm": "LSTM", "vmpo-gtrxl": "GTrXL", "asymmetric": "Asymm. AC"}

# Each method's hyperparameters come from its rl-zoo3 file: experiments/<file>.yml (paper) or <file>_cpu.yml.
FILES = {
    "ald": (ALD, "ald"),
    "vmpo-lstm": (VMPO, "vmpo"),
    "vmpo-gtrxl": (VMPO, "vmpo_gtrxl"),
    "asymmetric": (VMPO, "asymmetric"),
}
ALGOS = tuple(FILES)
FIXED_BUDGET = 1_000_000  # figure 6's env steps per run: its 12 runs took 21 min on two cores (2026-12-16)


@dataclass(frozen=True)
class Setting:
    """One line of a figure: a method with its file's hyperparameters, or with some of them changed."""

    name: str  # the stem of its run files
    algo: str
    label: str
    overrides: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Panel:
    """One table and one plot of a figure, over some of its settings."""

    name: str  # file stem: <name>.md, <name>.png, <name>_seeds.png ("table": table.md, comparison.png)
    title: str
    settings: tuple[str, ...]


@dataclass(frozen=True)
class Figure:
    env: str
    settings: tuple[Setting, ...]
    panels: tuple[Panel, ...]
    fixed_budget: bool = False  # run the whole budget (mean return and success), not until the threshold


def _methods(algos: tuple[str, ...] = ALGOS) -> tuple[Setting, ...]:
    return tuple(Setting(algo, algo, LABELS[algo]) for algo in algos)


def _ald(name: str, label: str, **overrides: Any) -> Setting:
    return Setting(name, "ald", label, overrides)


def _methods_panel(algos: tuple[str, ...] = ALGOS) -> Panel:
    return Panel("table", "the methods", algos)


# Figure 3 ran at alpha_V 0.1, the preset's value then (its runs stay: alpha_V 0 moves every setting alike).
_DPRL = tuple(
    _ald(f"ald-dprl{d}", f"DpRL {d}", target_dprl=float(d), distill_value_coef=0.1) for d in (1, 2, 5, 10)
)
_HOGWILD = tuple(
    _ald(f"ald-dprl5-nd{n}", f"N_D {n}", target_dprl=5.0, n_distill_workers=n, distill_value_coef=0.1)
    for n in (1, 2, 4)
)
FIGURES = {
    "4": Figure("IMaze-9-v0", _methods(), (_methods_panel(),)),
    "5": Figure(
        "IMaze-15-v0",
        (
            *_methods(),
            _ald("ald-value0", "alpha_V 0", distill_value_coef=0.0),
            _ald("ald-value0.1", "alpha_V 0.1", distill_value_coef=0.1),
            _ald("ald-value1", "alpha_V 1", distill_value_coef=1.0),
        ),
        (
            _methods_panel(),
            Panel("value_distillation", "value distillation", ("ald-value0", "ald-value0.1", "ald-value1")),
        ),
    ),
    "6": Figure("MetaFetch-4-v0", _methods(), (_methods_panel(),), fixed_budget=True),
    "3": Figure(
        "IMaze-15-v0",
        _DPRL + _HOGWILD,
        (
            Panel("dprl", "DpRL ratio, one distill thread", tuple(s.name for s in _DPRL)),
            Panel("hogwild", "HOGWILD! distill threads at DpRL 5", tuple(s.name for s in _HOGWILD)),
        ),
    ),
}
# Why the distilled actor lags the GTrXL, on I-Maze 9: the learner-side KL, replay size, K_A, actor size,
# alpha_V, the distill batch, the actor's learning rate and the learner's E-step. The study ran at alpha_V
# 0.1, the preset's value then, up to its "alpha_V 0" line (today's preset); _LAG_PRESET changes one setting.
_V = 0.1
_LAG = (
    _ald("ald-kl1", "learner KL 1", learner_kl_coef=1.0, distill_value_coef=_V),
    _ald("ald-kl0.1", "learner KL 0.1", learner_kl_coef=0.1, distill_value_coef=_V),
    _ald("ald-kl0", "learner KL 0", learner_kl_coef=0.0, distill_value_coef=_V),
    _ald(
        "ald-kl1-replay256",
        "KL 1, replay 8 batches",
        learner_kl_coef=1.0,
        replay_size=256,
        distill_value_coef=_V,
    ),
    _ald(
        "ald-kl1-replay96",
        "KL 1, replay 3 batches",
        learner_kl_coef=1.0,
        replay_size=96,
        distill_value_coef=_V,
    ),
    _ald("ald-kl1-ka1", "KL 1, K_A 1", learner_kl_coef=1.0, actor_update_interval=1, distill_value_coef=_V),
    _ald("ald-lstm64", "KL 0, LSTM 64 actor", policy_kwargs={"lstm_hidden_size": 64}, distill_value_coef=_V),
    _ald("ald-value0", "KL 0, alpha_V 0 (the CPU preset)", distill_value_coef=0.0),
)
# One change each to today's preset.
_LAG_PRESET = (
    _ald("ald-value0-lstm64", "the preset, LSTM 64 actor", policy_kwargs={"lstm_hidden_size": 64}),
    _ald("ald-value0-dprl5", "the preset, DpRL 5", target_dprl=5.0),
    _ald("ald-value0-db16", "the preset, distill batch 16", distill_batch_size=16),
    _ald("ald-value0-db64", "the preset, distill batch 64", distill_batch_size=64),
    _ald("ald-value0-dlr5e-4", "the preset, actor lr 5e-4", distill_learning_rate=5e-4),
    _ald("ald-value0-dlr2e-3", "the preset, actor lr 2e-3", distill_learning_rate=2e-3),
    _ald("ald-value0-estep", "the preset, importance-weighted E-step", estep_importance_weights=True),
    _ald("ald-value0-novtrace", "the preset, n-step returns (no V-trace)", use_vtrace=False),
    _ald("ald-value0-replay96", "the preset, replay 3 batches", replay_size=96),
    _ald("ald-value0-replay256", "the preset, replay 8 batches", replay_size=256),
    _ald("ald-value0-ka1", "the preset, K_A 1", actor_update_interval=1),
)
# Two gradient steps per batch for the learner, ALD's and the GTrXL baseline's.
_EPOCHS = (
    _ald("ald-value0-epochs2", "ALD, 2 epochs", n_epochs=2),
    Setting("vmpo-gtrxl", "vmpo-gtrxl", "GTrXL"),
    Setting("vmpo-gtrxl-epochs2", "vmpo-gtrxl", "GTrXL, 2 epochs", {"n_epochs": 2}),
)
FIGURES["lag"] = Figure(
    "IMaze-9-v0",
    _LAG + _LAG_PRESET + _EPOCHS,
    (
        Panel("lag", "what the actor's lag depends on", tuple(s.name for s in _LAG)),
        Panel("lag_preset", "one change to the preset", ("ald-value0", *(s.name for s in _LAG_PRESET))),
        Panel("epochs", "two learner epochs per batch", ("ald-value0", *(s.name for s in _EPOCHS))),
    ),
)
ORDER = ("4", "5", "6", "3")  # figure 3 last: it shares its ALD runs with figure 5's


def hyperparams(algo: str, preset: str, env_id: str) -> dict[str, Any]:
    """The experiment file's entry for the env (what ``python -m sb3_ald.train -conf`` would use)."""
    return load_preset(FILES[algo][1], preset, env_id)


def settings_of(setting: Setting, env_id: str, args: argparse.Namespace) -> dict[str, Any]:
    """Everything a run depends on: its resumption key."""
    params = hyperparams(setting.algo, args.preset, env_id)
    if setting.algo == "ald" and args.target_dprl is not None:
        params["target_dprl"] = args.target_dprl
    params.update(args.set)
    params.update(setting.overrides)
    config = {
        "algo": setting.algo,
        "env": env_id,
        "hyperparams": params,
        "steps": args.steps,
        "threshold": args.threshold,
        "patience": args.patience,
        "time_limit": args.time_limit,
        "actors": args.actors,
        "n_actors": args.n_actors,
    }
    return json.loads(json.dumps(config))  # as it reads back from disk


def canonical(setting: Setting, env_id: str, args: argparse.Namespace) -> str:
    """The run file stem: the first setting (the method itself, then the figures' in order) that runs with
    the same settings, so that figures share their runs (e.g. an ablation's value that is the file's)."""
    config = settings_of(setting, env_id, args)
    candidates = [Setting(setting.algo, setting.algo, LABELS[setting.algo])]
    candidates += [s for figure in FIGURES.values() for s in figure.settings if s.algo == setting.algo]
    return next(s.name for s in candidates if settings_of(s, env_id, args) == config)


def build(algo: str, env: Any, params: dict[str, Any], seed: int, **overrides: Any) -> VMPO:
    kwargs = {k: v for k, v in params.items() if k not in ("n_envs", "n_timesteps")}
    return FILES[algo][0](env=env, seed=seed, **{**kwargs, **overrides})


class Curve(BaseCallback):
    """Records the learning curve after each rollout, prints progress, and stops ``patience`` env steps
    after the threshold (``patience=None``: runs the whole budget)."""

    def __init__(
        self,
        name: str,
        threshold: float,
        patience: int | None,
        time_limit: float | None = None,
        print_every: int = 100_000,
    ) -> None:
        super().__init__()
        self.name, self.threshold, self.patience, self.print_every = name, threshold, patience, print_every
        self.time_limit = time_limit
        self.timed_out = False
        self.rows: list[tuple[int, float, float, float]] = []
        self.reached: tuple[int, float] | None = None

    def _on_training_start(self) -> None:
        self.began = time.perf_counter()
        self.next_print = self.print_every

    def _on_rollout_end(self) -> None:
        successes, episodes = self.model.ep_success_buffer, self.model.ep_info_buffer
        if len(successes) < successes.maxlen:
            return
        wall = time.perf_counter() - self.began
        success = float(np.mean(successes))
        self.rows.append((self.num_timesteps, wall, float(np.mean([e["r"] for e in episodes])), success))
        if self.reached is None and success >= self.threshold:
            self.reached = (self.num_timesteps, wall)
        if self.num_timesteps >= self.next_print:
            self.next_print += self.print_every
            print(
                f"  {self.name}: {self.num_timesteps:>9,} steps  {wall:6.0f} s  success {success:.2f}",
                flush=True,
            )

    def _on_step(self) -> bool:
        if self.time_limit is not None and time.perf_counter() - self.began > self.time_limit:
            self.timed_out = self.reached is None
            return False
        if self.patience is None or self.reached is None:
            return True
        return self.num_timesteps < self.reached[0] + self.patience


def run(
    setting: Setting, stem: str, seed: int, config: dict[str, Any], out: Path, args: argparse.Namespace
) -> dict[str, Any]:
    """Train one seed of a setting and write its curve (``<stem>_seed<k>.csv``) and result (``.json``)."""
    env_id, params, algo = config["env"], config["hyperparams"], setting.algo
    if args.actors == "vecenv":
        # In-process envs for the CPU preset: these envs take microseconds, subprocess pipes far more.
        vec_env_cls = DummyVecEnv if args.preset == "cpu" else SubprocVecEnv
        env = make_vec_env(env_id, n_envs=params["n_envs"], seed=seed, vec_env_cls=vec_env_cls)
        model = build(algo, env, params, seed, actors="vecenv")
    else:
        n_actors = args.n_actors or params["n_envs"]
        model = build(algo, env_id, params, seed, actors=args.actors, n_envs=n_actors)
    patience = None if args.fixed_budget else args.patience
    curve = Curve(f"{stem} seed {seed}", args.threshold, patience, args.time_limit)
    began = time.perf_counter()
    try:
        model.learn(args.steps, callback=curve)
    finally:
        model.close()
    wall = time.perf_counter() - began
    with open(out / f"{stem}_seed{seed}.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["env_steps", "wall_s", "return", "success"])
        writer.writerows(curve.rows)
    acting, learner = model.acting.time, model.learner_loop
    result = {
        "algo": stem,  # the run's name (a method's, or an ablation setting's)
        "method": algo,
        "seed": seed,
        "env_steps": model.num_timesteps,
        "wall_s": wall,
        "steps_to_threshold": curve.reached and curve.reached[0],
        "wall_s_to_threshold": curve.reached and curve.reached[1],
        "time_limited": curve.timed_out,
        # batched acting: env steps per second of acting; an actor pool: per CPU second of one actor
        "actor_sps": acting.total_items / max(acting.total_seconds, 1e-9),
        "env_sps": model.num_timesteps / wall,
        "learner_busy": learner.work.total_seconds / wall,
        "learner_idle": learner.starved.total_seconds / wall,  # waiting for data
        "learner_paced": learner.paced.total_seconds / wall,  # ALD: waiting for the distill workers
        "dprl": model.distillation.dprl if algo == "ald" else None,  # distilled per learner step
        "final_return": curve.rows[-1][2] if curve.rows else None,
        "final_success": curve.rows[-1][3] if curve.rows else None,
    }
    print(json.dumps(result), flush=True)
    record = {
        **result,
        "date": date.today().isoformat(),
        "machine": machine(),
        "command": args.command,
        "config": config,
    }
    (out / f"{stem}_seed{seed}.json").write_text(json.dumps(record, indent=2) + "\n")
    return record


def finished(out: Path, stem: str, seed: int, config: dict[str, Any]) -> dict[str, Any] | None:
    """The run's record if it is on disk, with its curve, and ran with these settings."""
    path, curve = out / f"{stem}_seed{seed}.json", out / f"{stem}_seed{seed}.csv"
    if not (path.exists() and curve.exists()):
        return None
    record = json.loads(path.read_text())
    if record.get("config") != config:
        print(f"  {stem} seed {seed}: settings changed since {record.get('date')}, running it again")
        return None
    return record


# ---------------------------------------------------------------------------------------------- tables
def _median(values: list[float | None]) -> float | None:
    values = [v for v in values if v is not None]
    return statistics.median(values) if values else None


def _missed(runs: list[dict[str, Any]], args: argparse.Namespace) -> str:
    missed = [r for r in runs if r["steps_to_threshold"] is None]
    if not missed:
        return ""
    if all(r["time_limited"] for r in missed):
        within = f" in {args.time_limit:.0f} s"
    else:
        within = "" if any(r["time_limited"] for r in missed) else f" in {args.steps / 1e6:g}M env steps"
    return f" ({len(missed)} of {len(runs)} seeds missed{within})"


def _to_threshold(runs: list[dict[str, Any]], args: argparse.Namespace) -> tuple[str, str]:
    steps = _median([r["steps_to_threshold"] for r in runs])
    wall = _median([r["wall_s_to_threshold"] for r in runs])
    return (
        f"{f'{steps / 1e6:.2f}M' if steps else 'not reached'}{_missed(runs, args)}",
        f"{wall:.0f}" if wall else "-",
    )


def _number(value: float | None, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def _share(runs: list[dict[str, Any]], key: str) -> str:
    value = _of(runs, key)
    return f"{100 * value:.0f}%" if value is not None else "-"


def _of(runs: list[dict[str, Any]], key: str) -> float | None:
    return _median([r.get(key) for r in runs])


def _markdown(columns: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    return "\n".join(lines + ["| " + " | ".join(row) + " |" for row in rows]) + "\n"


def methods_table(groups: dict[str, list[dict[str, Any]]], args: argparse.Namespace) -> str:
    """The comparison as markdown (figure 1's columns): medians over seeds; runs that missed say so."""
    to = f"to {args.threshold} success"
    columns = ["method", f"env steps {to}", f"wall-clock s {to}", "actor SPS", "env steps/s", "learner idle"]
    rows = [
        [
            LABELS[algo],
            *_to_threshold(runs, args),
            f"{_of(runs, 'actor_sps'):,.0f}",
            f"{_of(runs, 'env_sps'):,.0f}",
            _share(runs, "learner_idle"),
            _share(runs, "learner_paced") if algo == "ald" else "-",
        ]
        for algo, runs in groups.items()
    ]
    return _markdown([*columns, "learner waits for distillation"], rows)


def budget_table(groups: dict[str, list[dict[str, Any]]], args: argparse.Namespace) -> str:
    """A fixed budget: where each method ends (medians over seeds of the last 100 episodes)."""
    columns = ["method", "env steps", "mean return at the end", "success at the end", "wall-clock s"]
    rows = [
        [
            LABELS[algo],
            f"{_of(runs, 'env_steps') / 1e6:.2f}M",
            _number(_of(runs, "final_return"), ".2f"),
            _number(_of(runs, "final_success"), ".2f"),
            f"{_of(runs, 'wall_s'):.0f}",
            f"{_of(runs, 'actor_sps'):,.0f}",
            f"{_of(runs, 'env_sps'):,.0f}",
            _share(runs, "learner_idle"),
        ]
        for algo, runs in groups.items()
    ]
    return _markdown([*columns, "actor SPS", "env steps/s", "learner idle"], rows)


def ablation_table(
    groups: dict[str, list[dict[str, Any]]], labels: dict[str, str], args: argparse.Namespace
) -> str:
    """ALD's settings side by side: to the threshold, and the DpRL each held."""
    to = f"to {args.threshold} success"
    columns = ["setting", f"env steps {to}", f"wall-clock s {to}", "measured DpRL"]
    rows = [
        [
            labels[name],
            *_to_threshold(runs, args),
            _number(_of(runs, "dprl"), ".1f"),
            _share(runs, "learner_paced"),
            f"{_of(runs, 'env_sps'):,.0f}",
            _number(_of(runs, "final_success"), ".2f"),
        ]
        for name, runs in groups.items()
    ]
    return _markdown([*columns, "learner waits for distillation", "env steps/s", "success at the end"], rows)


# ---------------------------------------------------------------------------------------------- plots
def _curves(out: Path, groups: dict[str, list[dict[str, Any]]]) -> dict[str, list[tuple[int, np.ndarray]]]:
    """Each setting's per-seed curves, read from its runs' CSVs."""

    def load(stem: str, seed: int) -> np.ndarray:
        rows = list(csv.reader(open(out / f"{stem}_seed{seed}.csv")))[1:]
        return np.array(rows, dtype=float).reshape(-1, 4)

    return {name: [(r["seed"], load(r["algo"], r["seed"])) for r in runs] for name, runs in groups.items()}


def plot(
    out: Path,
    panel: Panel,
    groups: dict[str, list[dict[str, Any]]],
    labels: dict[str, str],
    title: str,
    args: argparse.Namespace,
) -> None:
    """Mean and range over seeds against env steps and wall-clock (success; and return on a fixed budget),
    and one line per seed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = _curves(out, groups)
    metrics = ((3, "success rate (last 100 episodes)"),)
    if args.fixed_budget:
        metrics = ((2, "mean return (last 100 episodes)"), *metrics)
    fig, axes = plt.subplots(len(metrics), 2, figsize=(11, 4 * len(metrics)), squeeze=False)
    for row, (metric, ylabel) in enumerate(metrics):
        for column, xlabel in ((0, "env steps"), (1, "wall-clock seconds")):
            ax = axes[row][column]
            for i, (name, seeds) in enumerate(curves.items()):
                runs = [c for _, c in seeds if len(c)]
                if not runs:
                    continue
                grid = np.linspace(0, min(c[-1, column] for c in runs), 200)
                ys = np.stack([np.interp(grid, c[:, column], c[:, metric]) for c in runs])
                ax.plot(grid, ys.mean(0), color=f"C{i}", label=labels[name])
                ax.fill_between(grid, ys.min(0), ys.max(0), color=f"C{i}", alpha=0.2)
            if metric == 3 and not args.fixed_budget:
                ax.axhline(args.threshold, color="grey", ls=":")
            ax.set_xlabel(xlabel)
            ax.set_ylabel(ylabel)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize="small")
    fig.suptitle(title)
    fig.tight_layout()
    stem = "comparison" if panel.name == "table" else panel.name
    fig.savefig(out / f"{stem}.png", dpi=100)
    plt.close(fig)

    fig, axes = plt.subplots(1, len(curves), figsize=(3.2 * len(curves), 3), sharey=True, squeeze=False)
    for ax, (name, runs) in zip(axes[0], curves.items(), strict=True):
        for seed, c in runs:
            if len(c):
                ax.plot(c[:, 0], c[:, 3], label=f"seed {seed}")
        ax.set_title(labels[name])
        ax.set_xlabel("env steps")
    axes[0][0].set_ylabel("success rate")
    if axes[0][0].get_legend_handles_labels()[0]:
        axes[0][0].legend()
    fig.tight_layout()
    fig.savefig(out / ("seeds.png" if panel.name == "table" else f"{panel.name}_seeds.png"), dpi=100)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------- figures
def acting(args: argparse.Namespace) -> str:
    if args.actors == "vecenv":
        return "batched acting over a VecEnv"
    n_actors = args.n_actors or "preset's n_envs"
    return f"{n_actors} {'actor processes' if args.actors == 'processes' else 'Ray actors'} at batch 1"


def reproduce(figure: Figure, out: Path, args: argparse.Namespace) -> dict[str, list[dict[str, Any]]]:
    """Run (or resume) every setting and seed of a figure, then write its tables, plots and summary."""
    args.fixed_budget = figure.fixed_budget
    out.mkdir(parents=True, exist_ok=True)
    records: dict[str, list[dict[str, Any]]] = {}
    for setting in figure.settings:
        stem = canonical(setting, figure.env, args)
        for seed in range(args.seeds):
            config = settings_of(setting, figure.env, args)
            record = None if args.fresh else finished(out, stem, seed, config)
            if record is None:
                record = run(setting, stem, seed, config, out, args)
            else:
                print(f"  {stem} seed {seed}: done on {record['date']}, skipped")
            records.setdefault(setting.name, []).append(record)
    labels = {s.name: s.label for s in figure.settings}
    for panel in figure.panels:
        groups = {name: records[name] for name in panel.settings if name in records}
        if panel.name == "table":
            markdown = (budget_table if figure.fixed_budget else methods_table)(groups, args)
            (out / "table.md").write_text(markdown)
        else:
            markdown = ablation_table(groups, labels, args)
            (out / f"{panel.name}.md").write_text(markdown)
        print(markdown)
        title = f"{figure.env}, {panel.title}, {args.preset} preset, {acting(args)}: {args.seeds} seeds"
        plot(out, panel, groups, labels, title, args)
    write_summary(out, args)
    return records


def write_summary(out: Path, args: argparse.Namespace) -> None:
    """``summary.json``: every run in the folder, from its JSON (figures sharing an env share a folder)."""
    runs = [json.loads(p.read_text()) for p in sorted(out.glob("*_seed*.json"))]
    summary = {
        "date": date.today().isoformat(),
        "machine": machine(),
        "command": args.command,
        "preset": args.preset,
        "actors": args.actors,
        "n_actors": args.n_actors,
        "hyperparams": {r["algo"]: r["config"]["hyperparams"] for r in runs},
        "threshold": args.threshold,
        "runs": runs,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")


def _setting(text: str) -> tuple[str, Any]:
    key, sep, value = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    return key, yaml.safe_load(value)


def parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--figure", nargs="+", choices=(*FIGURES, "all"), help="the paper's figures to run (or resume)"
    )
    parser.add_argument("--env", default="IMaze-9-v0", help="without --figure: the env of the comparison")
    parser.add_argument("--algos", nargs="+", default=list(ALGOS), choices=ALGOS, help="without --figure")
    parser.add_argument("--seeds", type=int, default=3, help="number of seeds (0 .. n-1)")
    parser.add_argument(
        "--steps", type=int, help=f"env steps at most per run (default 3M; figure 6: {FIXED_BUDGET:,})"
    )
    parser.add_argument("--preset", choices=("cpu", "paper"), default="cpu")
    parser.add_argument("--threshold", type=float, default=0.9)
    parser.add_argument(
        "--patience", type=int, default=100_000, help="env steps to go on after the threshold"
    )
    parser.add_argument("--target-dprl", type=float, help="ALD's DpRL ratio, instead of the preset's")
    parser.add_argument(
        "--set", nargs="+", type=_setting, default=[], metavar="KEY=VALUE", help="override hyperparameters"
    )
    parser.add_argument(
        "--actors", choices=ACTOR_KINDS, help="who steps the envs (default: the experiment files' actors)"
    )
    parser.add_argument("--n-actors", type=int, help="actor count of a pool (default: the preset's n_envs)")
    parser.add_argument("--time-limit", type=float, help="wall-clock seconds at most per run")
    parser.add_argument("--fresh", action="store_true", help="run again what is already on disk")
    parser.add_argument(
        "--out",
        type=Path,
        help="with --figure: the results root (default experiments/results); with --env: the folder "
        "(default experiments/results/<env>, or <env>-<actors> with an actor pool)",
    )
    return parser


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    args = parser().parse_args(argv)
    args.command = "python experiments/reproduce.py " + " ".join(argv)
    args.set = dict(args.set)
    if args.figure:
        names = ORDER if "all" in args.figure else [n for n in FIGURES if n in args.figure]
        jobs = [(FIGURES[n], n) for n in names]
    else:
        jobs = [(Figure(args.env, _methods(tuple(args.algos)), (_methods_panel(tuple(args.algos)),)), None)]
    if args.actors is None:  # the paper preset runs actor processes, the CPU preset batched acting
        kinds = {
            hyperparams(s.algo, args.preset, figure.env).get("actors", "vecenv")
            for figure, _ in jobs
            for s in figure.settings
        }
        args.actors = kinds.pop() if len(kinds) == 1 else "vecenv"
    if args.preset == "cpu":
        th.set_num_threads(1)  # two cores: intra-op threads only contend with the worker threads
    if args.actors == "processes":
        start_method_server()
    if args.actors == "ray":
        import ray

        if not ray.is_initialized():
            ray.init(address="local", include_dashboard=False)  # a local cluster of this machine's CPUs
    pool = "" if args.actors == "vecenv" else f"-{args.actors}"
    steps = args.steps
    for figure, number in jobs:
        args.steps = steps or (FIXED_BUDGET if figure.fixed_budget else 3_000_000)
        if number is None:
            out = args.out or Path("experiments/results") / f"{figure.env}{pool}"
        else:
            out = (args.out or Path("experiments/results")) / f"{figure.env}{pool}"
            print(f"figure {number}: {figure.env}, into {out}", flush=True)
        reproduce(figure, out, args)


if __name__ == "__main__":
    main()
