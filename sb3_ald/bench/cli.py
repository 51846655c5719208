"""`python -m sb3_ald.bench {actor,learner,distill,envs,pool,all}`: the system's performance figures.

(``actor`` to ``pool`` are measured by :mod:`sb3_ald.bench.throughput`; ``startup``, ``soak`` and
``external`` are their own runs, not in ``all``.)

- ``actor``: env steps per second of one actor at batch size 1 (one env, one torch thread,
  ``predict`` + ``env.step`` in a loop, as each of the paper's actor processes runs), per policy, per
  runtime of the exported LSTM actor (:mod:`sb3_ald.runtime`) and for sb3-contrib's RecurrentPPO;
  and the latency view: p50 / p99 microseconds of one acting step per runtime, without the env;
- ``learner``: learner updates per second (the objective's gradient step on a real batch) and runner
  passes per second, per GTrXL size (the public entry's, the paper's two), against the limit of their
  FLOPs at the machine's dense-matmul rate, and with ``--against REF`` against the code at a git ref, in
  one run (:mod:`sb3_ald.bench.learner`);
- ``distill``: agent steps distilled per second by N_D threads on the shared actor;
- ``envs``: raw env steps per second;
- ``pool``: env steps per second that the main process takes from ``--actors`` LSTM actors at
  batch 1 on an actor pool, with no learner, on local processes and on a local Ray cluster (when Ray
  is installed): the engines' overhead, side by side; and each pool's start-up time;
- ``startup``: seconds to the first env step and PSS of the process tree when ALD builds its envs
  from an env id, per way of building them, each in a fresh interpreter (:mod:`sb3_ald.bench.startup`);
- ``nodes``: env steps per second from Ray actors spread over ``--nodes`` local Ray nodes against the same
  actors on one node, side by side, and the bytes of one parameter publish (:mod:`sb3_ald.bench.nodes`);
- ``soak``: ALD on ``--actors`` actor processes (or ``--actors ray``: ``--n-actors`` Ray actors on ``--nodes``
  local Ray nodes, one replaced every ``--kill-node-every`` env steps) for ``--minutes`` while a random actor
  is killed every ``--kill-every`` seconds, with checkpoints and a resume halfway (:mod:`sb3_ald.bench.soak`;
  not in ``all``);
- ``external``: ALD (with each objective), the baselines and RecurrentPPO trained side by side on public
  memory benchmarks at one env-step budget, ``--seeds`` each, evaluated deterministically
  (:mod:`sb3_ald.bench.external`);
- ``profile``: where each second of one run of a CPU preset entry goes, per component
  (:mod:`sb3_ald.bench.profile`).

Every candidate is timed for the same wall time in each round, rounds rotate the order, and medians
(and ratios) are reported, so figures taken side by side in one run on a noisy machine compare.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from dataclasses import dataclass, field
from datetime import date
from pathlib import Path
from typing import Any

import torch as th

from sb3_ald.bench.external import ENVS, METHODS, bench_external
from sb3_ald.bench.learner import SIZES, bench_learner, table
from sb3_ald.bench.nodes import bench_nodes
from sb3_ald.bench.profile import bench_profile
from sb3_ald.bench.throughput import bench_actors, bench_distill, bench_envs, bench_pool
from sb3_ald.paper_envs import machine

#: Every option a subcommand may take, with its default and help; a subcommand may set its own.
OPTIONS: dict[str, dict[str, Any]] = {
    "--env": {"default": "IMaze-9-v0", "help": "the env id (default: %(default)s)"},
    "--seconds": {
        "type": float,
        "default": 2.0,
        "help": "wall time per candidate per round (default: %(default)s)",
    },
    "--rounds": {
        "type": int,
        "default": 5,
        "help": "rounds, in rotating order; medians (default: %(default)s)",
    },
    "--workers": {
        "type": int,
        "nargs": "+",
        "metavar": "N_D",
        "default": [1, 2, 4, 8],
        "help": "N_D values (default: 1 2 4 8)",
    },
    "--env-steps": {"type": int, "default": 200_000, "help": "env steps per run (default: %(default)s)"},
    "--actors": {"type": int, "default": 8, "help": "actor processes (default: %(default)s)"},
    "--nodes": {"type": int, "default": 3, "help": "Ray nodes for the actors (default: %(default)s)"},
    "--n-actors": {"type": int, "default": 8, "help": "actors with --actors ray (default: %(default)s)"},
    "--kill-node-every": {
        "type": int,
        "default": 0,
        "help": "env steps between Ray node kills, each node replaced; 0: never (default: %(default)s)",
    },
    "--minutes": {"type": float, "default": 10.0, "help": "how long to soak (default: %(default)s)"},
    "--kill-every": {
        "type": float,
        "default": 5.0,
        "help": "seconds between actor kills (default: %(default)s)",
    },
    "--out": {"type": Path, "help": "write the figures as JSON here"},
    "--envs": {
        "nargs": "+",
        "metavar": "ENV",
        "default": list(ENVS),
        "help": f"registered env ids (default: {' '.join(ENVS)})",
    },
    "--methods": {
        "nargs": "+",
        "choices": list(METHODS),
        "default": list(METHODS),
        "metavar": "METHOD",
        "help": f"of {', '.join(METHODS)} (default: {' '.join(METHODS)})",
    },
    "--seeds": {"type": int, "default": 5, "help": "seeds per method and env (default: %(default)s)"},
    "--steps": {
        "type": int,
        "help": "env steps per run (default: each env's budget in sb3_ald.bench.external)",
    },
    "--report": {"action": "store_true", "help": "tabulate the finished runs on disk, train nothing"},
    "--algo": {"choices": ["ald", "vmpo"], "default": "ald", "help": "the algorithm (default: %(default)s)"},
    "--sizes": {
        "nargs": "+",
        "choices": list(SIZES),
        "default": list(SIZES),
        "metavar": "SIZE",
        "help": f"learner sizes, of {', '.join(SIZES)} (default: all)",
    },
    "--against": {"metavar": "GIT_REF", "help": "also measure the code at this git ref, side by side"},
    "--learner-objective": {
        "choices": ["vmpo", "ppo"],
        "help": "the learner's objective (default: the preset entry's)",
    },
}


def _soak_actors(value: str) -> int | str:
    """``--actors`` of the soak: a count of actor processes, or the pool's kind."""
    if value in ("processes", "ray"):
        return value
    try:
        return int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a number of actors, processes or ray, got {value!r}") from None


@dataclass(frozen=True)
class Subcommand:
    """What a subcommand measures, the options it reads, and its own settings of some of them."""

    summary: str
    options: tuple[str, ...]
    own: dict[str, dict[str, Any]] = field(default_factory=dict)


_FIGURES = ("--env", "--seconds", "--rounds", "--out")
_SOAK = ("--env", "--actors", "--n-actors", "--nodes", "--kill-every", "--kill-node-every", "--minutes")
SUBCOMMANDS = {
    "actor": Subcommand(
        "env steps/s of one actor at batch 1, per policy and runtime; step latencies", _FIGURES
    ),
    "learner": Subcommand(
        "learner updates/s and runner passes/s per GTrXL size, against their FLOPs limit and older code",
        ("--sizes", "--against", "--seconds", "--rounds", "--out"),
    ),
    "distill": Subcommand(
        "agent steps distilled per second by N_D threads",
        (*_FIGURES, "--workers"),
        {"--seconds": {"help": "each N_D value runs seconds x rounds (default: %(default)s)"}},
    ),
    "envs": Subcommand(
        "raw env steps/s of the paper's envs",
        ("--env-steps", "--rounds", "--out"),
        {"--rounds": {"help": "runs per env, one seed each; medians (default: %(default)s)"}},
    ),
    "pool": Subcommand(
        "env steps/s from actor pools (processes, Ray), and their start-up", (*_FIGURES, "--actors")
    ),
    "nodes": Subcommand(
        "env steps/s of Ray actors spread over several local Ray nodes against one node; publish bytes",
        (*_FIGURES, "--actors", "--nodes"),
        {
            "--actors": {"default": 6, "help": "Ray actors (default: %(default)s)"},
            "--seconds": {"default": 10.0, "help": "wall time per pool per round (default: %(default)s)"},
            "--rounds": {"default": 3, "help": "rounds, in rotating order; medians (default: %(default)s)"},
        },
    ),
    "soak": Subcommand(
        "ALD on an actor pool while actors (and Ray nodes) are killed, with checkpoints and a resume",
        (*_SOAK, "--out"),
        {
            "--actors": {
                "type": _soak_actors,
                "default": 8,
                "help": "the number of actor processes, or the pool: processes or ray (with --n-actors "
                "actors on --nodes local Ray nodes) (default: %(default)s)",
            },
            "--kill-every": {"help": "seconds between actor kills, 0: never (default: %(default)s)"},
        },
    ),
    "startup": Subcommand(
        "seconds to the first env step and PSS, per way of building the envs",
        ("--env", "--rounds", "--out"),
        {
            "--rounds": {
                "help": "fresh interpreters per way, in rotating order; medians (default: %(default)s)"
            }
        },
    ),
    "external": Subcommand(
        "ALD (each objective), the baselines and RecurrentPPO side by side on public memory benchmarks",
        ("--envs", "--methods", "--seeds", "--steps", "--out", "--report"),
        {
            "--out": {
                "default": Path("experiments/results/external"),
                "help": "the folder of the runs, the table and the curves (default: %(default)s)",
            }
        },
    ),
    "profile": Subcommand(
        "seconds per component (acting, env, runner, learner forward and backward, distillation, logging) of "
        "one run of a CPU preset entry",
        ("--env", "--algo", "--steps", "--learner-objective", "--out"),
        {
            "--steps": {"type": int, "default": 30_000, "help": "env steps (default: %(default)s)"},
            "--out": {
                "type": Path,
                "default": Path("experiments/results/profile"),
                "help": "where the JSON and the table go (default: %(default)s)",
            },
        },
    ),
    "all": Subcommand(
        "actor, learner, distill, envs and pool, in one run",
        (*_FIGURES, "--sizes", "--workers", "--env-steps", "--actors"),
        {
            "--sizes": {"help": "learner's sizes (default: all)"},
            "--workers": {"help": "distill's N_D values (default: 1 2 4 8)"},
            "--env-steps": {"help": "envs' steps per run (default: %(default)s)"},
            "--actors": {"help": "pool's actor processes (default: %(default)s)"},
        },
    ),
}


def build_parser() -> argparse.ArgumentParser:
    """The command line: one subcommand per measurement, each with only the options it reads."""
    parser = argparse.ArgumentParser(
        prog="python -m sb3_ald.bench",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    subcommands = parser.add_subparsers(dest="what", required=True, metavar="{" + ",".join(SUBCOMMANDS) + "}")
    for name, subcommand in SUBCOMMANDS.items():
        # no abbreviations: `envs --env X` would otherwise set --env-steps
        sub = subcommands.add_parser(
            name, help=subcommand.summary, description=f"{subcommand.summary}.", allow_abbrev=False
        )
        for option in subcommand.options:
            sub.add_argument(option, **{**OPTIONS[option], **subcommand.own.get(option, {})})
    return parser


def main(argv: list[str] | None = None) -> None:
    args = build_parser().parse_args(argv)
    if args.what == "external":
        th.set_num_threads(1)
        bench_external(args.envs, args.seeds, args.steps, args.out, args.methods, args.report)
        return
    if args.what == "soak":
        _report_soak(args)
        return
    if args.what == "profile":
        from sb3_ald.registry import register_envs

        register_envs(args.env)
        bench_profile(args.env, args.algo, args.steps, args.out, args.learner_objective)
        return
    if args.what == "startup":
        _report_startup(args)
        return

    th.set_num_threads(1)
    benches = {
        "actor": lambda: bench_actors(args.env, args.seconds, args.rounds),
        "learner": lambda: bench_learner(
            args.sizes, args.seconds, args.rounds, getattr(args, "against", None)
        ),
        "distill": lambda: bench_distill(args.env, args.seconds * args.rounds, args.workers),
        "envs": lambda: bench_envs(args.env_steps, args.rounds),
        "pool": lambda: bench_pool(args.env, args.seconds, args.rounds, args.actors),
        "nodes": lambda: bench_nodes(args.env, args.seconds, args.rounds, args.actors, args.nodes),
    }
    chosen = [name for name in benches if name != "nodes"] if args.what == "all" else [args.what]
    results = {}
    for name in chosen:
        results[name] = benches[name]()
        unit = {"actor": "env steps/s", "learner": "agent steps/s", "distill": "agent steps/s"}.get(
            name, "env steps/s"
        )
        where = {"envs": "the paper's envs", "learner": "each size's env"}.get(name, getattr(args, "env", ""))
        print(f"{name} ({unit}, median of {args.rounds} rounds, 1 torch thread, {where})")
        for key, sps in results[name]["median_sps"].items():
            print(f"  {key:60s} {sps:>12,.0f}")
        for key, ratio in results[name].get("ratios", {}).items():
            print(f"  {key:60s} {ratio:>11.1f}x")
        for key, seconds in results[name].get("startup_s", {}).items():
            print(f"  {key + ' start-up (s)':60s} {seconds:>12.1f}")
        if name == "learner":
            print(table(results[name]))
        for key, counts in results[name].get("actors_per_node", {}).items():
            print(f"  {key + ' actors per node':60s} {' / '.join(map(str, counts)):>12s}")
        for key, weight in results[name].get("publish", {}).items():
            sizes = f"{weight['parameters']:>12,} {weight['bytes']:>10,}"
            print(f"  {key + ' publish: parameters, bytes':60s} {sizes}")
        for key, latency in results[name].get("latency_us", {}).items():
            p50, p99 = latency["p50_us"], latency["p99_us"]
            print(f"  {key + ' step latency p50 / p99 (us)':60s} {p50:>5.1f} / {p99:.1f}")
    if args.out:
        report = {"date": date.today().isoformat(), "machine": machine(), "args": vars(args), **results}
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=2, default=str) + "\n")
        print(f"wrote {args.out}")
        if "learner" in results:  # the table beside the figures
            heading = f"Learner updates, {machine()}, {date.today().isoformat()}, `{_command(argv)}`"
            args.out.with_suffix(".md").write_text(f"{heading}\n\n{table(results['learner'])}\n")


def _command(argv: list[str] | None) -> str:
    """The command line that ran, for the record."""
    import sys

    return " ".join(["python -m sb3_ald.bench", *(sys.argv[1:] if argv is None else argv)])


def _report_startup(args: argparse.Namespace) -> None:
    from sb3_ald.bench.startup import bench_startup

    with tempfile.TemporaryDirectory(prefix="sb3-ald-startup-") as scratch:
        result = bench_startup(args.env, args.rounds, Path(scratch))
    print(
        f"startup ({args.env}, median of {args.rounds} fresh interpreters): first env step, PSS of the tree"
    )
    for name, m in result["median"].items():
        print(f"  {name:66s} {m['seconds']:6.1f} s {m['pss_mb']:8,.0f} MB {m['processes']:4.0f} processes")
    if args.out:
        report = {
            "date": date.today().isoformat(),
            "machine": machine(),
            "args": vars(args),
            "startup": result,
        }
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=2, default=str) + "\n")
        print(f"wrote {args.out}")


def _report_soak(args: argparse.Namespace) -> None:
    from sb3_ald.bench.soak import soak

    counted = isinstance(args.actors, int)
    pool, n_actors = ("processes", args.actors) if counted else (args.actors, args.n_actors)
    result = soak(
        args.minutes,
        args.env,
        n_actors,
        args.kill_every,
        actors=pool,
        nodes=args.nodes,
        kill_node_every=args.kill_node_every,
    )
    for key, value in result.items():
        if key != "rss_samples_mb":
            print(f"  {key:28s} {value}")
    if args.out:
        report = {"date": date.today().isoformat(), "machine": machine(), "args": vars(args), "soak": result}
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=2, default=str) + "\n")
        print(f"wrote {args.out}")
