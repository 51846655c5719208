"""The benchmark commands run and report what they claim to measure (tiny budgets here)."""

import ast
import json
import re
from pathlib import Path

import gymnasium as gym
import pytest

import sb3_ald  # noqa: F401
from envs.bench import main as env_bench_main
from sb3_ald.bench.cli import main
from sb3_ald.bench.external import ENVS
from sb3_ald.bench.throughput import actor_sps
from sb3_ald.policies import LstmPolicy


def test_actor_sps_counts_env_steps():
    env = gym.make("IMaze-9-v0")
    policy = LstmPolicy(env.observation_space, env.action_space, lambda _: 1e-4)
    calls = []

    def predict(obs, state, start):
        calls.append(start[0])
        return policy.predict(obs, state, start)

    sps = actor_sps(predict, env, seconds=0.2, warmup=5)
    assert sps > 0 and len(calls) > 5
    assert calls[0]  # the first step starts an episode


def test_actor_bench_writes_its_table(tmp_path, capsys):
    out = tmp_path / "actor.json"
    main(["actor", "--seconds", "0.05", "--rounds", "1", "--out", str(out)])
    report = json.loads(out.read_text())["actor"]
    assert set(report["median_sps"]) == {
        "LstmPolicy (32)",
        "LstmPolicy (32), exported, numpy runtime",
        "LstmPolicy (32), exported, onnx runtime",
        "LstmPolicy (32), exported, torchscript runtime",
        "GTrXLPolicy (2 layers)",
        "GTrXLPolicy (4 layers)",
        "sb3-contrib RecurrentPPO MlpLstmPolicy (32)",
    }
    assert all(v > 0 for v in report["median_sps"].values())
    assert json.loads(out.read_text())["machine"]
    latency = report["latency_us"]
    assert set(latency) == {"torch (LstmPolicy.act)", "numpy", "onnx", "torchscript"}
    assert all(0 < m["p50_us"] <= m["p99_us"] for m in latency.values())
    printed = capsys.readouterr().out
    assert "LstmPolicy / RecurrentPPO" in printed and "numpy step latency p50 / p99 (us)" in printed


def test_learner_distill_and_env_benches_report_positive_rates(tmp_path):
    out = tmp_path / "all.json"
    main(["learner", "--sizes", "entry", "--seconds", "0.05", "--rounds", "1", "--out", str(out)])
    learner = json.loads(out.read_text())["learner"]
    assert set(learner["median_sps"]) == {
        "entry, this code: learner update",
        "entry, this code: learner runner",
    }
    assert all(v > 0 for v in learner["median_sps"].values())
    built = learner["built"]["this code"]["entry"]
    assert built["samples"] == 8 * 20 and built["flops"]["update"] > built["flops"]["runner"] > 0
    assert learner["matmul_flops_per_s"] > 0
    assert "| entry | this code |" in out.with_suffix(".md").read_text()
    main(["distill", "--seconds", "0.2", "--rounds", "1", "--workers", "1", "2", "--out", str(out)])
    distill = json.loads(out.read_text())["distill"]["median_sps"]
    assert set(distill) == {"N_D = 1", "N_D = 2"} and all(v > 0 for v in distill.values())
    main(["envs", "--env-steps", "2000", "--rounds", "1", "--out", str(out)])
    assert len(json.loads(out.read_text())["envs"]["median_sps"]) == 4


def test_env_bench_writes_its_table(tmp_path):
    out = tmp_path / "envs.json"
    env_bench_main(["--envs", "IMaze-9-v0", "--steps", "1000", "--repeats", "1", "--out", str(out)])
    assert json.loads(out.read_text())["envs"]["IMaze-9-v0"]["median_sps"] > 0


def test_pool_bench_compares_processes_with_ray(tmp_path):
    pytest.importorskip("ray")
    out = tmp_path / "pool.json"
    main(["pool", "--seconds", "0.5", "--rounds", "1", "--actors", "2", "--out", str(out)])
    pool = json.loads(out.read_text())["pool"]
    assert set(pool["median_sps"]) == {"processes (2 actors)", "ray (2 actors)"}
    assert all(v > 0 for v in pool["median_sps"].values())
    assert pool["ratios"]["processes / ray"] > 0 and all(s > 0 for s in pool["startup_s"].values())


def test_pool_bench_runs_on_processes_alone_without_ray(tmp_path, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "ray" else real(name, *a)
    )
    out = tmp_path / "pool.json"
    main(["pool", "--seconds", "0.5", "--rounds", "1", "--actors", "2", "--out", str(out)])
    pool = json.loads(out.read_text())["pool"]
    assert set(pool["median_sps"]) == {"processes (2 actors)"} and "ratios" not in pool


def test_soak_kills_checkpoints_resumes_and_reports(tmp_path):
    out = tmp_path / "soak.json"
    main(["soak", "--minutes", "0.1", "--kill-every", "0.01", "--actors", "2", "--out", str(out)])
    report = json.loads(out.read_text())["soak"]
    assert report["env_steps"] > report["resumed_at_env_steps"] > 0  # it went on after the resume
    assert report["actors_killed"] >= 2  # at least one in each half
    assert report["actors_replaced"] <= report["actors_killed"]
    assert report["env_steps_lost"] <= report["actors_killed"] * report["n_steps"]
    assert report["checkpoints_reloaded"] == report["checkpoints_written"] >= 1
    assert report["non_finite_skipped"] == 0


@pytest.mark.slow  # a 3-node Ray cluster and three Ray pools' start-up (about a minute)
def test_the_ray_soak_loses_nodes_and_replaces_their_actors(tmp_path):
    import sb3_ald.bench.cluster  # noqa: F401  # the loopback for the nodes, set before Ray is imported

    pytest.importorskip("ray")
    out = tmp_path / "soak.json"
    kills = ["--kill-every", "0", "--kill-node-every", "1000", "--minutes", "0.6", "--out", str(out)]
    main(["soak", "--actors", "ray", "--n-actors", "3", "--nodes", "3", *kills])
    report = json.loads(out.read_text())["soak"]
    assert report["nodes_killed"] >= 2 and report["actors_killed"] == 0, report  # at least one a half
    assert 0 < report["actors_replaced"] <= report["actors_on_killed_nodes"], report
    # a Ray actor killed from outside reports none; its env's count does: a lost node's actor lost only the
    # trajectory it was stepping
    lost = report["lost_per_replaced_actor_from_envs"]["node lost"]
    assert lost["replaced"] > 0 and 0 <= lost["max"] < report["n_steps"], report
    assert report["lost_per_killed_actor_at_most"] == report["n_steps"]
    assert report["checkpoints_reloaded"] == report["checkpoints_written"] >= 1


def test_startup_bench_measures_seconds_memory_and_processes(tmp_path, monkeypatch):
    from sb3_ald.bench import startup

    monkeypatch.setattr(startup, "OPTIONS", {"in-process": "ENV, n_envs=2, vec_env_cls=DummyVecEnv"})
    out = tmp_path / "startup.json"
    main(["startup", "--rounds", "1", "--out", str(out)])
    measured = json.loads(out.read_text())["startup"]["median"]["in-process"]
    assert measured["seconds"] > 0 and measured["pss_mb"] > 0
    assert measured["processes"] == 1 and measured["n_envs"] == 2


def test_profile_splits_a_run_into_components_that_add_up(tmp_path):
    from sb3_ald.bench.profile import bench_profile

    result = bench_profile("IMaze-9-v0", "ald", 320, tmp_path)
    seconds = result["components_s"]
    learner = {"learner forward", "learner backward + optimizer"}
    assert set(seconds) == {"env", "acting", "runner", *learner, "distillation", "logging", "other"}
    assert all(seconds[name] > 0 for name in ("env", "acting", "runner", "learner forward", "distillation"))
    assert sum(seconds.values()) == pytest.approx(result["profiled_s"])
    assert result["n_updates"] > 0 and result["threaded_wall_s"] > 0 and result["synchronous_wall_s"] > 0
    table = (tmp_path / "IMaze-9-v0_ald.md").read_text()
    assert "| learner backward + optimizer |" in table and "Threaded" in table
    assert result["default_learns_in_thread"] is True and "learns in its thread here" in table  # 640 steps


def test_the_default_envs_step_in_subprocesses():
    from stable_baselines3.common.vec_env import SubprocVecEnv

    from sb3_ald import ALD
    from sb3_ald.vmpo import default_n_envs

    model = ALD("LstmPolicy", "IMaze-9-v0")
    try:
        assert isinstance(model.env, SubprocVecEnv) and model.n_envs == default_n_envs()
        assert 8 <= default_n_envs() <= 30
    finally:
        model.close()


#: each subcommand's options and the default its help shows (None: no default to show)
SUBCOMMAND_OPTIONS = {
    "actor": {"--env": "IMaze-9-v0", "--seconds": "2.0", "--rounds": "5", "--out": None},
    "learner": {"--sizes": None, "--against": None, "--seconds": "2.0", "--rounds": "5", "--out": None},
    "distill": {
        "--env": "IMaze-9-v0",
        "--seconds": "2.0",
        "--rounds": "5",
        "--workers": "1 2 4 8",
        "--out": None,
    },
    "envs": {"--env-steps": "200000", "--rounds": "5", "--out": None},
    "pool": {"--env": "IMaze-9-v0", "--seconds": "2.0", "--rounds": "5", "--actors": "8", "--out": None},
    "nodes": {
        "--env": "IMaze-9-v0",
        "--seconds": "10.0",
        "--rounds": "3",
        "--out": None,
        "--actors": "6",
        "--nodes": "3",
    },
    "soak": {
        "--env": "IMaze-9-v0",
        "--actors": "8",
        "--n-actors": "8",
        "--nodes": "3",
        "--kill-every": "5.0",
        "--kill-node-every": "0",
        "--minutes": "10.0",
        "--out": None,
    },
    "startup": {"--env": "IMaze-9-v0", "--rounds": "5", "--out": None},
    "external": {
        "--envs": " ".join(ENVS),
        "--methods": "ald ald-ppo vmpo-lstm gtrxl-ppo ppo_lstm",
        "--seeds": "5",
        "--steps": None,
        "--out": "experiments/results/external",
        "--report": None,
    },
    "profile": {
        "--env": "IMaze-9-v0",
        "--algo": "ald",
        "--steps": "30000",
        "--learner-objective": None,
        "--out": "experiments/results/profile",
    },
    "all": {
        "--env": "IMaze-9-v0",
        "--seconds": "2.0",
        "--rounds": "5",
        "--sizes": None,
        "--workers": "1 2 4 8",
        "--env-steps": "200000",
        "--actors": "8",
        "--out": None,
    },
}


def option_helps(help_text: str) -> dict[str, str]:
    """Each option of an argparse help text -> its help, its wrapped lines joined (argparse wraps after a
    hyphen too: ``popgym-`` ends a line)."""
    entries: dict[str, str] = {}
    option = None
    for line in help_text.split("options:", 1)[1].splitlines():
        if match := re.match(r"  (--[a-z-]+)", line):
            option = match.group(1)
            entries[option] = line
        elif option is not None and line.strip():
            entries[option] += ("" if entries[option].endswith("-") else " ") + line.strip()
    return {option: " ".join(text.split()) for option, text in entries.items()}


def test_bench_help_names_the_command_and_its_subcommands(capsys):
    with pytest.raises(SystemExit) as exited:
        main(["--help"])
    assert exited.value.code == 0
    printed = capsys.readouterr().out
    assert (
        printed.startswith("usage: python -m sb3_ald.bench ")
        and "{" + ",".join(SUBCOMMAND_OPTIONS) + "}" in printed
    )


@pytest.mark.parametrize("subcommand", SUBCOMMAND_OPTIONS)
def test_each_bench_subcommand_lists_only_its_options_with_their_defaults(subcommand, capsys):
    with pytest.raises(SystemExit) as exited:
        main([subcommand, "--help"])
    assert exited.value.code == 0
    printed = capsys.readouterr().out
    assert printed.startswith(f"usage: python -m sb3_ald.bench {subcommand} ")
    helps = option_helps(printed)
    expected = SUBCOMMAND_OPTIONS[subcommand]
    assert set(helps) == set(expected)
    for option, default in expected.items():
        if default is not None:
            assert f"(default: {default})" in helps[option], helps[option]


def test_a_bench_subcommand_refuses_another_ones_option(capsys):
    with pytest.raises(SystemExit) as exited:
        main(["envs", "--env", "IMaze-9-v0"])
    assert exited.value.code == 2 and "unrecognized arguments: --env" in capsys.readouterr().err


ROOT = Path(__file__).resolve().parents[1]
HARNESS = "sb3_ald.bench"


def harness_imports(source: str, module: str) -> list[str]:
    """What the module `module` (its dotted name) imports of the harness, anywhere in it (a function's lazy
    import too): ``import``, ``from`` (relative ones resolved) and ``importlib.import_module("...")``."""
    package = module.split(".")[:-1]  # a package's __init__ and a plain module alike
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join([*package[: len(package) - node.level + 1], *filter(None, [base])])
            names = [base, *(f"{base}.{alias.name}" for alias in node.names)]
        elif isinstance(node, ast.Call):
            names = [a.value for a in node.args if isinstance(a, ast.Constant) and isinstance(a.value, str)]
        else:
            continue
        found += [name for name in names if name == HARNESS or name.startswith(f"{HARNESS}.")]
    return found


@pytest.mark.parametrize(
    ("source", "module", "imports_it"),
    [
        ("import sb3_ald.bench.cli", "sb3_ald.zoo", True),
        ("from sb3_ald.bench import cli", "sb3_ald.zoo", True),
        ("from sb3_ald import ALD, bench", "sb3_ald.zoo", True),
        ("def f():\n    from .bench.external import ENVS", "sb3_ald.zoo", True),
        ("from . import bench", "sb3_ald.__init__", True),
        ("from .. import bench", "sb3_ald.learning.runner", True),
        ("importlib.import_module('sb3_ald.bench.soak')", "sb3_ald.zoo", True),
        ("from sb3_ald import ALD", "sb3_ald.zoo", False),
        ("from envs.bench import machine", "sb3_ald.paper_envs", False),
        ("from . import paper_envs", "sb3_ald.__init__", False),
        ("from .. import objective", "sb3_ald.learning.runner", False),
    ],
)
def test_the_harness_import_check_sees_every_way_of_importing(source, module, imports_it):
    assert bool(harness_imports(source, module)) == imports_it


def test_no_product_module_imports_the_benchmark_harness():
    """sb3_ald/bench/ is the harness: the product (everything else in sb3_ald) works without it."""
    harness = ROOT / "sb3_ald" / "bench"
    product = [p for p in sorted((ROOT / "sb3_ald").rglob("*.py")) if not p.is_relative_to(harness)]
    assert ROOT / "sb3_ald" / "zoo.py" in product and ROOT / "sb3_ald" / "__init__.py" in product
    offenders = {}
    for path in product:
        module = ".".join(path.relative_to(ROOT).with_suffix("").parts)
        if found := harness_imports(path.read_text(), module):
            offenders[str(path.relative_to(ROOT))] = found
    assert offenders == {}


def test_the_learner_bench_takes_older_code_from_a_git_ref(tmp_path):
    from sb3_ald.bench.learner import ROOT, checkout, table

    if not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    assert (checkout("HEAD", tmp_path) / "sb3_ald" / "__init__.py").is_file()
    with pytest.raises(ValueError, match="--against needs a git ref"):
        checkout("no-such-ref-anywhere", tmp_path / "none")
    built = {"samples": 160, "flops": {"update": 10**9, "runner": 10**8}}
    runs = {"update": [30.0, 10.0, 20.0], "runner": [100.0]}
    result = {
        "matmul_flops_per_s": 5e10,
        "threads": 1,
        "built": {"this code": {"entry": built}, "old": {"entry": built}},
        "runs": {"this code": {"entry": runs}, "old": {"entry": {"update": [10.0], "runner": [50.0]}}},
    }
    text = table(result)
    assert "| entry | this code | 20 | 3,200 | 100 | 1 | 50 | 40% |" in text
    assert "- entry: updates 2.00x, runner passes 2.00x (this code / old)" in text
