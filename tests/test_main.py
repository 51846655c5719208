"""`python -m sb3_ald`, the main job: train with the CPU preset, deploy the actor, say how it went."""

import importlib
import json
import multiprocessing
import statistics
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from sb3_ald.__main__ import REFERENCE, deployed_episodes, main
from sb3_ald.ald import ALD
from sb3_ald.export import write_actor
from sb3_ald.policies import LstmPolicy
from sb3_ald.runtime import NumpyActor

ROOT = Path(__file__).resolve().parents[1]


def test_main_job_ends_with_a_verdict_and_writes_model_log_and_actor(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(["--max-steps", "640", "--n-envs", "4", "--eval-episodes", "2", "--out", str(out)])
    printed = capsys.readouterr().out
    assert code == 1  # 640 env steps cannot reach 0.9 success, and the verdict says so
    assert "ALD did NOT reach 0.90 success on IMaze-9-v0 within" in printed
    assert f"the committed figure is {REFERENCE['IMaze-9-v0']['steps'] / 1e6:.2f}M env steps" in printed
    assert "The deployed actor (numpy, no torch) succeeded in" in printed
    model = ALD.load(out / "ald_IMaze-9-v0.zip")
    assert model.n_envs == 4 and model.learning_rate == 1e-3  # the CPU preset, with the override
    assert NumpyActor(out / "actor.npz").hidden_size == 32
    assert any((out / "tensorboard").rglob("events.out.tfevents.*"))


def test_main_job_on_actor_processes(tmp_path, capsys):
    code = main(
        [
            "--max-steps",
            "300",
            "--actors",
            "processes",
            "--n-envs",
            "2",
            "--eval-episodes",
            "1",
            "--out",
            str(tmp_path),
        ]
    )
    assert code == 1 and "deployable actor" in capsys.readouterr().out
    assert ALD.load(tmp_path / "ald_IMaze-9-v0.zip").actors == "processes"
    assert multiprocessing.active_children() == []


def test_the_verdicts_reference_is_the_committed_figure():
    summary = json.loads((ROOT / REFERENCE["IMaze-9-v0"]["source"] / "summary.json").read_text())
    assert summary["preset"] == "cpu" and summary["actors"] == "vecenv" and summary["threshold"] == 0.9
    runs = [r for r in summary["runs"] if r["algo"] == "ald"]
    assert REFERENCE["IMaze-9-v0"]["steps"] == statistics.median(r["steps_to_threshold"] for r in runs)
    seconds = statistics.median(r["wall_s_to_threshold"] for r in runs)
    assert abs(REFERENCE["IMaze-9-v0"]["seconds"] - seconds) < 0.05


#: each command line -> the module whose main() it runs
CLIS = {
    "sb3_ald": "sb3_ald.__main__",
    "sb3_ald.bench": "sb3_ald.bench.cli",
    "sb3_ald.export": "sb3_ald.export",
    "envs": "envs.__main__",
    "envs.bench": "envs.bench",
    "envs.pictures": "envs.pictures",
}


@pytest.mark.parametrize("command", CLIS)
def test_every_cli_names_itself_as_the_user_typed_it(command, capsys):
    with pytest.raises(SystemExit) as exited:
        importlib.import_module(CLIS[command]).main(["--help"])
    assert exited.value.code == 0
    assert capsys.readouterr().out.startswith(f"usage: python -m {command} ")


def test_python_m_sb3_ald_help_reads_as_typed():
    out = subprocess.run(
        [sys.executable, "-m", "sb3_ald", "--help"], capture_output=True, text=True, check=True, cwd=ROOT
    ).stdout
    assert out.startswith("usage: python -m sb3_ald ") and "a registered env id" in out


def test_main_job_on_an_env_without_success_reports_returns_and_exits_0(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["--env", "CartPole-v1", "--max-steps", "640", "--n-envs", "2", "--eval-episodes", "2"]
    code = main([*args, "--out", str(out)])
    printed = capsys.readouterr().out
    assert code == 0  # no success to reach: training to the budget is the job done
    no_success = "CartPole-v1 reports no success (no info['is_success']), so ALD trained for the whole budget"
    assert no_success in printed
    assert "640 env steps, mean return " in printed and " over the last " in printed
    assert "The deployed actor (numpy, no torch) scored a mean return of " in printed
    assert "over 2 new episodes." in printed
    assert ALD.load(out / "ald_CartPole-v1.zip").n_envs == 2  # the preset's default: entry, with the override
    assert (out / "actor.npz").is_file()


def test_main_job_carries_a_presets_vecnormalize_into_the_actor(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["--env", "CartPoleNoVel-v1", "--max-steps", "320", "--n-envs", "2", "--eval-episodes", "1"]
    code = main([*args, "--out", str(out)])
    printed = capsys.readouterr().out
    assert code == 0 and "CartPoleNoVel-v1 reports no success" in printed
    statistics_file = (
        out / "ald_CartPoleNoVel-v1" / "vecnormalize.pkl"
    )  # where python -m sb3_ald.export looks
    assert statistics_file.is_file() and str(statistics_file) in printed
    assert "obs_normalization" in NumpyActor(out / "actor.npz").meta  # the actor normalises as training did


@pytest.mark.parametrize(
    "env_id, reports_success", [("IMaze-9-v0", True), ("CartPole-v1", False), ("Pendulum-v1", False)]
)
def test_the_deployed_actor_plays_discrete_and_box_actions(tmp_path, env_id, reports_success):
    env = gym.make(env_id)
    policy = LstmPolicy(env.observation_space, env.action_space, lambda _: 1e-4)
    actor = write_actor(policy, tmp_path / "actor", "numpy")
    deployed = deployed_episodes(actor, env, episodes=2, seed=0)
    assert deployed.episodes == 2 and np.isfinite(deployed.mean_return)
    assert (deployed.success is not None) == reports_success


@pytest.mark.parametrize(
    "args, named", [(["--env", "NoSuchEnv-v0"], "--env"), (["--eval-episodes", "0"], "--eval-episodes")]
)
def test_a_bad_argument_exits_2_naming_it(args, named, capsys):
    with pytest.raises(SystemExit) as exited:
        main(args)
    assert exited.value.code == 2
    error = capsys.readouterr().err
    assert f"error: argument {named}" in error and args[1] in error
