"""Side by side on public memory benchmarks: ALD (each objective), the baselines and RecurrentPPO.

    python -m sb3_ald.bench external [--envs CartPoleNoVel-v1 ...] [--seeds 5] [--steps N] \\
        [--methods ald ald-ppo ...] [--out experiments/results/external]

The methods: ALD with V-MPO (``ald``) and with PPO (``ald-ppo``), the LSTM baseline with V-MPO
(``vmpo-lstm``), the GTrXL trained with PPO (``gtrxl-ppo``) and sb3-contrib's RecurrentPPO (``ppo_lstm``).

Each run trains one method on one env for the env's budget (``BUDGETS``, RecurrentPPO's rl-zoo3
budget where it has one; ``--steps`` overrides), records its training curve (mean return of the last 100
episodes after every rollout), then evaluates the deterministic policy for 20 episodes on an env
seeded apart (with the training ``VecNormalize`` statistics, frozen). ALD and VMPO-LSTM take their CPU
preset's entry for the env (else its ``default:``), as ``python -m sb3_ald.train`` would; RecurrentPPO
takes rl-zoo3's tuned ``ppo_lstm`` entry, else that file's defaults. One JSON and one CSV per run
under ``<out>/runs/``: a rerun skips the runs already there with the same settings, and goes on from
the checkpoint an unfinished run left (every ``CHECKPOINT_EVERY`` env steps). ``<out>/external.md``
holds the table (mean +- std over seeds of the deterministic return, wall-clock) and ``<out>/<env>.png``
the curves. Needs rl-zoo3 (``sb3-ald[zoo]``); popgym and MiniGrid (``sb3-ald[benchmarks]``) for theirs.
"""

from __future__ import annotations

import csv
import json
import math
import os
import statistics
import time
from datetime import date
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import yaml
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecNormalize

from sb3_ald.paper_envs import machine
from sb3_ald.preset import constructor_kwargs, linear_schedules, load_preset, normalize_kwargs
from sb3_ald.registry import register_envs

ENVS = (
    "CartPoleNoVel-v1",
    "PendulumNoVel-v1",
    "popgym-RepeatPreviousEasy-v0",
    "popgym-NoisyPositionOnlyCartPoleEasy-v0",
    "popgym-VelocityOnlyCartPoleEasy-v0",
    "MiniGrid-MemoryS7-v0",
)
METHODS = {
    "ald": "ALD",
    "ald-ppo": "ALD-PPO",
    "vmpo-lstm": "VMPO-LSTM",
    "gtrxl-ppo": "GTrXL-PPO",
    "ppo_lstm": "RecurrentPPO",
}
# each of our methods: its algorithm, its CPU preset family, and the policy that family is for
FAMILIES = {
    "ald": ("ALD", "ald", "LstmPolicy"),
    "ald-ppo": ("ALD", "ald_ppo", "LstmPolicy"),
    "vmpo-lstm": ("VMPO", "vmpo", "LstmPolicy"),
    "gtrxl-ppo": ("APPO", "vmpo_gtrxl_ppo", "GTrXLPolicy"),
}
BUDGETS = {
    "CartPoleNoVel-v1": 100_000,
    "PendulumNoVel-v1": 100_000,
    "popgym-RepeatPreviousEasy-v0": 100_000,
    "popgym-NoisyPositionOnlyCartPoleEasy-v0": 100_000,
    "popgym-VelocityOnlyCartPoleEasy-v0": 100_000,
    "MiniGrid-MemoryS7-v0": 500_000,
}
# What every method's envs need (a preset's own env_wrapper comes first): MiniGrid's observations are a
# dict with a text mission; the image alone is the task.
WRAPPERS = {"MiniGrid-MemoryS7-v0": "minigrid.wrappers.ImgObsWrapper"}
# env steps between a run's checkpoints (RecurrentPPO on MiniGrid: about 12 minutes on two cores)
CHECKPOINT_EVERY = 50_000


def ppo_lstm_settings(env_id: str) -> tuple[dict[str, Any], dict[str, Any] | None, int]:
    """rl-zoo3's ``ppo_lstm`` entry for ``env_id`` (else its ``default:``) as RecurrentPPO's arguments, its
    VecNormalize arguments (rl-zoo3 normalises rewards too) and its n_envs."""
    import rl_zoo3
    from torch import nn

    entries = yaml.safe_load((Path(rl_zoo3.__file__).parent / "hyperparams" / "ppo_lstm.yml").read_text())
    entry = dict(entries.get(env_id, entries["default"]))
    normalize = normalize_kwargs(entry)
    n_envs = entry.pop("n_envs", 1)
    for key in ("n_timesteps", "policy", "normalize"):
        entry.pop(key, None)
    entry = linear_schedules(entry)
    if isinstance(entry.get("policy_kwargs"), str):
        entry["policy_kwargs"] = eval(entry["policy_kwargs"], {"dict": dict, "nn": nn})  # as rl-zoo3 does
    return entry, normalize, n_envs


class _Curve(BaseCallback):
    """Mean return of the last 100 training episodes after every rollout; ``wall_s`` goes on from
    ``elapsed`` (the seconds a resumed run had already trained)."""

    def __init__(self, rows: list[list[float]] | None = None, elapsed: float = 0.0) -> None:
        super().__init__()
        self.rows: list[list[float]] = list(rows or [])
        self.elapsed = elapsed

    def _on_training_start(self) -> None:
        self.began = time.perf_counter()

    def seconds(self) -> float:
        return self.elapsed + time.perf_counter() - self.began

    def _on_rollout_end(self) -> None:
        episodes = self.model.ep_info_buffer
        if episodes:
            self.rows.append([self.num_timesteps, self.seconds(), float(np.mean([e["r"] for e in episodes]))])

    def _on_step(self) -> bool:
        return True


class _Checkpoint(BaseCallback):
    """Saves the model (and its VecNormalize statistics) with the curve so far every ``every`` env steps,
    so a run cut off (a session's end; RecurrentPPO takes hours on MiniGrid) goes on from there."""

    def __init__(self, stem: Path, config: dict[str, Any], curve: _Curve, every: int) -> None:
        super().__init__()
        self.stem, self.config, self.curve, self.every = stem, config, curve, every

    def _on_training_start(self) -> None:
        self.last = self.num_timesteps

    def _on_rollout_end(self) -> None:
        if self.num_timesteps - self.last < self.every:
            return
        self.last = self.num_timesteps
        self.stem.parent.mkdir(parents=True, exist_ok=True)
        # the model and statistics go to files of their own step, and the JSON that names them is written
        # aside and renamed in last, so a run stopped mid-write still resumes from its previous checkpoint
        step = self.num_timesteps
        self.model.save(_checkpoint(self.stem, f"{step}.zip"))
        env = self.model.get_env()
        if isinstance(env, VecNormalize):
            env.save(str(_checkpoint(self.stem, f"{step}.pkl")))
        state = {"config": self.config, "rows": self.curve.rows, "wall_s": self.curve.seconds(), "step": step}
        aside = _checkpoint(self.stem, "json.tmp")
        aside.write_text(json.dumps(state) + "\n")
        previous = _checkpoint_step(self.stem)
        os.replace(aside, _checkpoint(self.stem, "json"))
        if previous is not None and previous != step:
            _remove_checkpoint_files(self.stem, previous)

    def _on_step(self) -> bool:
        return True


def _checkpoint(stem: Path, suffix: str) -> Path:
    return stem.with_name(f"{stem.name}.checkpoint.{suffix}")


def _checkpoint_step(stem: Path) -> int | None:
    """The env step of the run's last whole checkpoint, if it has one."""
    path = _checkpoint(stem, "json")
    return json.loads(path.read_text())["step"] if path.exists() else None


def _remove_checkpoint_files(stem: Path, step: int | None = None) -> None:
    """Delete the files of the checkpoint at env step `step`, or every checkpoint file of the run."""
    for path in stem.parent.glob(f"{stem.name}.checkpoint.{'*' if step is None else f'{step}.*'}"):
        path.unlink()


def _resume(stem: Path, config: dict[str, Any], seed: int) -> tuple[Any, _Curve] | None:
    """The checkpointed model of an unfinished run with these settings, and its curve so far; else None.

    The model goes on from its saved weights, optimiser and step count; SB3 does not save the episode
    statistics or the random generators, so the curve's window restarts and the run is not the one an
    uninterrupted run would have been.
    """
    path = _checkpoint(stem, "json")
    if not path.exists():
        return None
    state = json.loads(path.read_text())
    if state["config"] != config:
        return None
    step = state["step"]
    env = make_envs(config["env"], config["wrapper"], config["n_envs"], seed)
    if config["normalize"] is not None:
        env = VecNormalize.load(str(_checkpoint(stem, f"{step}.pkl")), env)
    model = _algorithm(config["method"]).load(_checkpoint(stem, f"{step}.zip"), env=env)
    return model, _Curve(state["rows"], state["wall_s"])


def _algorithm(method: str) -> Any:
    if method == "ppo_lstm":
        from sb3_contrib import RecurrentPPO

        return RecurrentPPO
    import sb3_ald

    return getattr(sb3_ald, FAMILIES[method][0])


def settings(method: str, env_id: str) -> dict[str, Any]:
    """What a method's run on an env is built from: the preset entry (or rl-zoo3's), its wrapper and
    VecNormalize arguments; also the run's resumption key."""
    if method == "ppo_lstm":
        _, normalize, n_envs = ppo_lstm_settings(env_id)
        entry: dict[str, Any] = {"rl-zoo3 ppo_lstm entry": env_id}
    else:
        entry = load_preset(FAMILIES[method][1], "cpu", env_id)
        normalize, n_envs = normalize_kwargs(entry), entry.get("n_envs", 8)
    wrapper = entry.get("env_wrapper", WRAPPERS.get(env_id))
    config = {"method": method, "env": env_id, "entry": entry, "wrapper": wrapper, "normalize": normalize}
    return json.loads(json.dumps({**config, "n_envs": n_envs}, default=str))


def make_envs(env_id: str, wrapper: str | None, n_envs: int, seed: int) -> VecEnv:
    """``n_envs`` envs in a DummyVecEnv, each behind ``wrapper`` (rl-zoo3's ``env_wrapper`` syntax)."""
    wrapper_class = None
    if wrapper is not None:
        from rl_zoo3.utils import get_wrapper_class

        wrapper_class = get_wrapper_class({"env_wrapper": wrapper})
    return make_vec_env(
        env_id, n_envs=n_envs, seed=seed, wrapper_class=wrapper_class, vec_env_cls=DummyVecEnv
    )


def build(config: dict[str, Any], seed: int) -> Any:
    """The model of a run: its envs (wrapped and normalised as the settings say) and the algorithm."""
    env = make_envs(config["env"], config["wrapper"], config["n_envs"], seed)
    if config["normalize"] is not None:
        env = VecNormalize(env, **config["normalize"])
    cls = _algorithm(config["method"])
    if config["method"] == "ppo_lstm":
        kwargs, _, _ = ppo_lstm_settings(config["env"])
        return cls("MlpLstmPolicy", env, seed=seed, **kwargs)
    kwargs = constructor_kwargs(load_preset(FAMILIES[config["method"]][1], "cpu", config["env"]))
    kwargs.pop("n_envs", None)
    kwargs.setdefault("policy", FAMILIES[config["method"]][2])
    return cls(env=env, seed=seed, async_learner=False, **kwargs)  # one seed, one result


def with_training_statistics(env: VecEnv, train_env: VecEnv) -> VecEnv:
    """An evaluation env normalised as the training envs are (observations only), the statistics frozen."""
    if not isinstance(train_env, VecNormalize):
        return env
    env = VecNormalize(env, training=False, norm_obs=train_env.norm_obs, norm_reward=False)
    env.obs_rms = train_env.obs_rms
    return env


def _eval_env(model: Any, config: dict[str, Any], seed: int) -> VecEnv:
    """One env seeded apart from training, with the training observation statistics, frozen."""
    return with_training_statistics(
        make_envs(config["env"], config["wrapper"], 1, seed + 1000), model.get_env()
    )


def _run_of(method: str, env_id: str, seed: int, steps: int, out: Path) -> tuple[Path, dict[str, Any]]:
    """A run's file stem and its settings (the resumption key)."""
    register_envs(env_id)
    return out / "runs" / f"{env_id}_{method}_seed{seed}", {**settings(method, env_id), "steps": steps}


def finished(stem: Path, config: dict[str, Any]) -> dict[str, Any] | None:
    """The run's record if it is on disk, with its curve, and ran with these settings."""
    if not (stem.with_suffix(".json").exists() and stem.with_suffix(".csv").exists()):
        return None
    record = json.loads(stem.with_suffix(".json").read_text())
    return record if record["config"] == config else None


def run(
    method: str,
    env_id: str,
    seed: int,
    steps: int,
    out: Path,
    n_eval: int = 20,
    checkpoint_every: int = CHECKPOINT_EVERY,
) -> dict[str, Any]:
    """Train and evaluate one run, or read it back if it is on disk with the same settings; an
    unfinished run with a checkpoint goes on from it."""
    stem, config = _run_of(method, env_id, seed, steps, out)
    record = finished(stem, config)
    if record is not None:
        print(f"  {env_id} {method} seed {seed}: done on {record['date']}, skipped", flush=True)
        return record
    resumed = _resume(stem, config, seed)
    if resumed is not None:
        model, curve = resumed
        print(f"  {env_id} {method} seed {seed}: resumed at {model.num_timesteps} env steps", flush=True)
    else:
        model, curve = build(config, seed), _Curve()
    try:
        model.learn(
            steps - model.num_timesteps,
            callback=[curve, _Checkpoint(stem, config, curve, checkpoint_every)],
            reset_num_timesteps=resumed is None,
        )
        seconds = curve.seconds()
        eval_env = _eval_env(model, config, seed)
        mean, std = evaluate_policy(model, eval_env, n_eval_episodes=n_eval, deterministic=True)
        eval_env.close()
    finally:
        getattr(model, "close", model.get_env().close)()
    stem.parent.mkdir(parents=True, exist_ok=True)
    with open(stem.with_suffix(".csv"), "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["env_steps", "wall_s", "return"])
        writer.writerows(curve.rows)
    record = {
        "env": env_id,
        "method": method,
        "seed": seed,
        "env_steps": model.num_timesteps,
        "wall_s": seconds,
        "eval_deterministic": float(mean),
        "eval_deterministic_std": float(std),
        "train_return_last100": curve.rows[-1][2] if curve.rows else None,
        "date": date.today().isoformat(),
        "machine": machine(),  # wall-clock compares only within one machine
        "config": config,
    }
    stem.with_suffix(".json").write_text(json.dumps(record, indent=2) + "\n")
    _remove_checkpoint_files(stem)
    print(json.dumps({k: v for k, v in record.items() if k != "config"}), flush=True)
    return record


class _Summary(NamedTuple):
    """One method's row on one env: its seeds' mean, population std, worst, count and median wall-clock."""

    mean: float
    std: float
    worst: float
    n: int
    wall: float


def table(records: list[dict[str, Any]]) -> str:
    """Deterministic evaluation (mean +- std over seeds, the worst seed, and each) and wall-clock per env and
    method, the wall-clock also as a multiple of VMPO-LSTM's on that env; then, where ALD ran with both
    objectives, which one won on each env and by how much."""
    lines = [
        "| env | method | env steps | seeds | deterministic return (mean +- std over seeds) | worst seed "
        "| per seed | wall-clock s (median) | x VMPO-LSTM's wall-clock |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    summary: dict[tuple[str, str], _Summary] = {}
    envs = dict.fromkeys(r["env"] for r in records)
    for env_id in envs:
        runs_of = {
            method: sorted((r for r in records if r["env"] == env_id and r["method"] == method), key=_seed)
            for method in METHODS
        }
        walls = {m: statistics.median(r["wall_s"] for r in runs) for m, runs in runs_of.items() if runs}
        for method, runs in runs_of.items():
            if not runs:
                continue
            returns = [r["eval_deterministic"] for r in runs]
            mean, std = statistics.mean(returns), statistics.pstdev(returns)
            summary[env_id, method] = _Summary(mean, std, min(returns), len(returns), walls[method])
            seeds = " / ".join(f"{x:.2f}" for x in returns)
            returns_cell, worst = f"{mean:.2f} +- {std:.2f}", f"{min(returns):.2f}"
            cells = [
                env_id,
                METHODS[method],
                f"{runs[0]['env_steps']:,}",
                str(len(runs)),
                returns_cell,
                worst,
            ]
            ratio = f"{walls[method] / walls['vmpo-lstm']:.2f}" if "vmpo-lstm" in walls else ""
            cells += [seeds, f"{walls[method]:.0f}", ratio]
            lines.append(f"| {' | '.join(cells)} |")
    both = [env_id for env_id in envs if {(env_id, "ald"), (env_id, "ald-ppo")} <= summary.keys()]
    if both:
        lines += [
            "",
            "| env | ALD with V-MPO | ALD with PPO | the objective that won | by "
            "| standard error of the difference | worst seed (V-MPO / PPO) | PPO's wall-clock / V-MPO's |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for env_id in both:
            lines.append(_objectives_row(env_id, summary[env_id, "ald"], summary[env_id, "ald-ppo"]))
    return "\n".join(lines) + "\n"


def _objectives_row(env_id: str, vmpo: _Summary, ppo: _Summary) -> str:
    """The winner by mean, with what a user weighs it against: the seeds' noise on the difference (a
    difference inside it is not a win to build a preset on), the worst seeds and the cost."""
    winner = "PPO" if ppo.mean > vmpo.mean else "V-MPO" if vmpo.mean > ppo.mean else "neither"
    n_min = min(vmpo.n, ppo.n)
    error = f"{math.sqrt(vmpo.std**2 / (vmpo.n - 1) + ppo.std**2 / (ppo.n - 1)):.2f}" if n_min > 1 else ""
    cells = [
        env_id,
        f"{vmpo.mean:.2f}",
        f"{ppo.mean:.2f}",
        winner,
        f"{abs(ppo.mean - vmpo.mean):.2f}",
        error,
        f"{vmpo.worst:.2f} / {ppo.worst:.2f}",
        f"{ppo.wall / vmpo.wall:.2f}",
    ]
    return f"| {' | '.join(cells)} |"


def _seed(record: dict[str, Any]) -> int:
    return record["seed"]


def plot(records: list[dict[str, Any]], out: Path) -> None:
    """One figure per env: each method's training return (mean and range over seeds) against env steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for env_id in dict.fromkeys(r["env"] for r in records):
        fig, ax = plt.subplots(figsize=(6, 4))
        for i, method in enumerate(METHODS):
            curves = []
            for r in records:
                if r["env"] == env_id and r["method"] == method:
                    rows = list(csv.reader(open(out / "runs" / f"{env_id}_{method}_seed{r['seed']}.csv")))[1:]
                    if rows:
                        curves.append(np.array(rows, dtype=float))
            if not curves:
                continue
            grid = np.linspace(0, min(c[-1, 0] for c in curves), 100)
            ys = np.stack([np.interp(grid, c[:, 0], c[:, 2]) for c in curves])
            ax.plot(grid, ys.mean(0), color=f"C{i}", label=METHODS[method])
            ax.fill_between(grid, ys.min(0), ys.max(0), color=f"C{i}", alpha=0.2)
        ax.set_xlabel("env steps")
        ax.set_ylabel("training return (last 100 episodes)")
        ax.set_title(env_id)
        if ax.get_legend_handles_labels()[0]:
            ax.legend()
        fig.tight_layout()
        fig.savefig(out / f"{env_id}.png", dpi=100)
        plt.close(fig)


def bench_external(
    envs: list[str],
    seeds: int,
    steps: int | None,
    out: Path,
    methods: list[str] | None = None,
    report: bool = False,
) -> dict[str, Any]:
    """Every method and seed on every env, one after the other; then the table and the curves. With
    ``report``, nothing trains: the table and curves hold the runs already on disk with today's settings."""
    jobs = [
        (method, env_id, seed, steps or BUDGETS.get(env_id, 100_000))
        for env_id in envs
        for method in methods or METHODS
        for seed in range(seeds)
    ]
    if report:
        records = [r for r in (finished(*_run_of(*job, out)) for job in jobs) if r is not None]
        if not records:
            raise FileNotFoundError(f"no finished run under {out / 'runs'} for these envs and methods")
    else:
        records = [run(*job, out) for job in jobs]
    markdown = table(records)
    (out / "external.md").write_text(markdown)
    plot(records, out)
    print(markdown)
    return {"runs": [{k: v for k, v in r.items() if k != "config"} for r in records]}
