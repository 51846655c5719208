"""python -m sb3_ald.train / enjoy / record_video: rl-zoo3's commands, with ALD and VMPO."""

import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
ALD_ON_IMAZE = ["--algo", "ald", "--env", "IMaze-9-v0"]
ALD_CPU = ["-conf", str(ROOT / "experiments" / "ald_cpu.yml")]
FOUR_ENVS = ["-params", "n_envs:4", "batch_size:4"]


def zoo(module: str, *args: str, cwd: Path) -> str:
    result = subprocess.run(
        [sys.executable, "-m", f"sb3_ald.{module}", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-4000:]
    return result.stdout


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """An ALD run of rl-zoo3's train with the CPU preset, 4 envs, evaluations and checkpoints."""
    logs = tmp_path_factory.mktemp("logs")
    zoo(
        "train",
        *ALD_ON_IMAZE,
        *ALD_CPU,
        *"-n 3000 --seed 1 --eval-freq 1000 --save-freq 1000 -P".split(),
        *["-f", str(logs), "-tb", str(logs / "tb")],
        *FOUR_ENVS,
        cwd=logs,
    )
    return logs


def test_train_writes_rl_zoo3_outputs(trained):
    run = trained / "ald" / "IMaze-9-v0_1"
    assert (run / "IMaze-9-v0.zip").is_file() and (run / "best_model.zip").is_file()
    assert list(run.glob("rl_model_*_steps.zip")) and (run / "evaluations.npz").is_file()
    assert (run / "IMaze-9-v0" / "config.yml").is_file()
    assert list((trained / "tb").glob("IMaze-9-v0*/ALD_1"))


def test_enjoy_runs_the_trained_actor(trained):
    out = zoo("enjoy", *ALD_ON_IMAZE, "-f", str(trained), "--no-render", "-n", "300", cwd=trained)
    assert "Episode Length" in out or "Mean episode length" in out


def test_continue_training_from_a_saved_model(trained):
    model = trained / "ald" / "IMaze-9-v0_1" / "IMaze-9-v0.zip"
    zoo(
        "train",
        *ALD_ON_IMAZE,
        *ALD_CPU,
        "-i",
        str(model),
        "-n",
        "1000",
        "-f",
        str(trained),
        *FOUR_ENVS,
        cwd=trained,
    )
    assert (trained / "ald" / "IMaze-9-v0_2" / "IMaze-9-v0.zip").is_file()


@pytest.mark.slow
def test_record_video(trained):
    zoo(
        "record_video",
        *ALD_ON_IMAZE,
        "-f",
        str(trained),
        "-n",
        "50",
        "-o",
        str(trained / "videos"),
        cwd=trained,
    )
    assert list((trained / "videos").glob("*.mp4"))


@pytest.mark.slow
def test_vmpo_baseline_in_subprocess_envs(tmp_path):
    conf = str(ROOT / "experiments" / "vmpo_gtrxl_cpu.yml")
    args = ["--algo", "vmpo", "--env", "IMaze-9-v0", "-conf", conf, "-n", "600", "-f", str(tmp_path)]
    zoo("train", *args, "--vec-env", "subproc", "-params", "n_envs:2", "batch_size:2", cwd=tmp_path)
    assert (tmp_path / "vmpo" / "IMaze-9-v0_1" / "IMaze-9-v0.zip").is_file()


@pytest.mark.slow
def test_train_runs_on_actor_processes_with_frequencies_in_env_steps(tmp_path):
    """`actors` is a hyperparameter like any other: rl-zoo3's n_envs envs become that many actors,
    and --eval-freq still counts env steps although on_step now runs once per env step."""
    zoo(
        "train",
        *ALD_ON_IMAZE,
        *ALD_CPU,
        *"-n 3000 --seed 1 --eval-freq 1000 --eval-episodes 2".split(),
        *["-f", str(tmp_path)],
        *["-params", "n_envs:2", "batch_size:4", "actors:'processes'"],
        cwd=tmp_path,
    )
    run = tmp_path / "ald" / "IMaze-9-v0_1"
    assert (run / "IMaze-9-v0.zip").is_file()
    assert list(np.load(run / "evaluations.npz")["timesteps"]) == [1000, 2000, 3000]


@pytest.mark.parametrize("algo", ["ald", pytest.param("vmpo", marks=pytest.mark.slow)])
def test_train_falls_back_to_the_default_entry_for_any_env(algo, tmp_path):
    out = zoo("train", "--algo", algo, "--env", "CartPole-v1", "-n", "400", "-f", str(tmp_path), cwd=tmp_path)
    assert "Using 'default' hyperparameters" in out
    assert (tmp_path / algo / "CartPole-v1_1" / "CartPole-v1.zip").is_file()


def test_optimize_samples_ald_and_vmpo_hyperparameters(tmp_path):
    import subprocess
    import sys

    pytest.importorskip("pandas")  # rl-zoo3 writes its study report with it
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "sb3_ald.train",
            "--algo",
            "ald",
            "--env",
            "IMaze-9-v0",
            "-conf",
            str(ROOT / "experiments" / "ald_cpu.yml"),
            "-params",
            "n_envs:4",
            "-optimize",
            "--n-trials",
            "2",
            "--n-timesteps",
            "800",
            "--n-jobs",
            "1",
            "--sampler",
            "random",
            "--pruner",
            "median",
            "--n-evaluations",
            "2",
            "--eval-episodes",
            "1",
            "-f",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=tmp_path,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "Number of finished trials:  2" in done.stdout
    for name in (
        "target_dprl",
        "d_model",
        "n_epochs",
        "vtrace_lambda",
        "eps_alpha",
        "lstm_hidden_size",
        "ent_coef",
    ):
        assert f"{name}:" in done.stdout, name
    (report,) = (tmp_path / "ald").glob("report_IMaze-9-v0_2-trials-800-random-median_*.csv")
    summary = subprocess.run(
        [
            sys.executable,
            str(ROOT / "experiments" / "study_summary.py"),
            str(report),
            "--command",
            "the study",
        ],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout
    assert "2 trials: " in summary and "the study" in summary
    assert summary.count("\n| ") == 1 + 2, summary  # the header and one row per trial
    for name in ("target_dprl", "d_model", "learning_rate"):
        assert f" {name} |" in summary.splitlines()[8], name


def test_the_study_summary_names_a_report_without_trials(tmp_path):
    import subprocess
    import sys

    report = tmp_path / "report_empty.csv"
    report.write_text("number,value,state\n")
    done = subprocess.run(
        [sys.executable, str(ROOT / "experiments" / "study_summary.py"), str(report), "--command", "c"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2 and f"the report {report} holds no trials" in done.stderr


@pytest.mark.parametrize("n_actions", [0, 1])
def test_the_samplers_bound_a_gaussian_policys_mean_and_covariance_apart(n_actions):
    """rl-zoo3 passes the action size for Box actions, else 0: a Gaussian trust region has two bounds."""
    optuna = pytest.importorskip("optuna")
    from sb3_ald.zoo_samplers import sample_ald_params, sample_vmpo_params

    common = {
        "learning_rate": 1e-3,
        "dual_learning_rate": 1e-2,
        "n_steps": 20,
        "batch_size": 8,
        "n_epochs": 4,
        "vtrace_lambda": 0.8,
        "eps_eta": 0.1,
        "ent_coef": 0.01,
        "lstm_hidden_size": 64,
        "head_layer": 0,
    }
    bounds = {"eps_alpha_mean": 0.05, "eps_alpha_cov": 5e-4} if n_actions else {"eps_alpha": 0.004}
    vmpo = sample_vmpo_params(optuna.trial.FixedTrial(common | bounds), n_actions, 8, {})
    assert vmpo == {
        k: v for k, v in (common | bounds).items() if k not in ("lstm_hidden_size", "head_layer")
    } | {"policy_kwargs": {"lstm_hidden_size": 64}}
    layered = sample_vmpo_params(
        optuna.trial.FixedTrial(common | bounds | {"head_layer": 64}), n_actions, 8, {}
    )
    assert layered["policy_kwargs"] == {"lstm_hidden_size": 64, "net_arch": [64]}
    ald_only = {"target_dprl": 2.0, "distill_value_coef": 0.0, "d_model": 64, "n_layers": 2, "input_conv": 4}
    ald = sample_ald_params(optuna.trial.FixedTrial(common | bounds | ald_only), n_actions, 8, {})
    assert ald["learner_policy_kwargs"] == {
        "d_model": 64,
        "n_layers": 2,
        "n_heads": 4,
        "head_dim": 16,
        "mem_len": 32,
        "input_conv": 4,
    }
    assert {k: ald[k] for k in bounds} == bounds and ("eps_alpha" in ald) == (n_actions == 0)


def test_train_finds_popgym_ids_without_gym_packages(tmp_path):
    """popgym registers its ids when imported: the commands import it for ``--env`` (as --gym-packages)."""
    pytest.importorskip("popgym")
    env = ["--algo", "ald", "--env", "popgym-RepeatPreviousEasy-v0"]
    zoo("train", *env, "-n", "320", "-f", str(tmp_path), *FOUR_ENVS, cwd=tmp_path)
    config = (
        tmp_path / "ald" / "popgym-RepeatPreviousEasy-v0_1" / "popgym-RepeatPreviousEasy-v0" / "config.yml"
    )
    assert "GTrXLPolicy" in config.read_text()  # the preset's popgym entry: an ALD with its small GTrXL


def test_a_missing_env_package_is_named_with_its_extra(monkeypatch):
    from sb3_ald.zoo import _register_env_package

    monkeypatch.setitem(sys.modules, "popgym", None)  # what an install without popgym imports
    for env_id in [env_id for env_id in gym.registry if env_id.startswith("popgym-")]:
        monkeypatch.delitem(gym.registry, env_id)  # nor has it registered them (another test imported it)
    with pytest.raises(ImportError, match=r"sb3-ald\[benchmarks\]"):
        _register_env_package(["--algo", "ald", "--env", "popgym-RepeatPreviousEasy-v0"])
    _register_env_package(["--algo", "ald", "--env", "IMaze-9-v0"])  # ours need nothing
    _register_env_package(["--algo", "ald", "--env"])  # rl-zoo3's own parser reports that one


def test_the_ppo_samplers_suggest_ppos_own_settings_and_none_of_v_mpos():
    optuna = pytest.importorskip("optuna")
    from sb3_ald.zoo_samplers import sample_ald_ppo_params, sample_appo_params

    ppo = {"learning_rate": 1e-3, "n_steps": 20, "batch_size": 8, "n_epochs": 4, "n_minibatches": 2,
           "clip_range": 0.2, "vtrace_lambda": 0.8, "ent_coef": 0.0, "max_grad_norm": 0.5,
           "lstm_hidden_size": 64, "head_layer": 0}  # fmt: skip
    appo = sample_appo_params(optuna.trial.FixedTrial(ppo), 0, 8, {})
    assert appo["learner_objective"] == "ppo" and appo["n_minibatches"] == 2 and appo["clip_range"] == 0.2
    assert not {"eps_alpha", "eps_eta", "dual_learning_rate"} & appo.keys()
    ald_only = {
        "target_dprl": 10.0,
        "actor_update_interval": 5,
        "d_model": 64,
        "n_layers": 1,
        "input_conv": 1,
    }
    ald = sample_ald_ppo_params(optuna.trial.FixedTrial(ppo | ald_only), 0, 8, {})
    assert ald["learner_objective"] == "ppo" and ald["learner_policy_kwargs"]["d_model"] == 64
    assert ald["actor_update_interval"] == 5
    from sb3_ald.zoo import DEFAULT_CONFIGS, EXPERIMENTS

    assert all((EXPERIMENTS / name).is_file() for name in DEFAULT_CONFIGS.values())
