"""`python -m sb3_ald`, the main job: train with the CPU preset, deploy the actor, say how it went."""

import json
import multiprocessing
import statistics
from pathlib import Path

from sb3_ald.__main__ import REFERENCE, main
from sb3_ald.ald import ALD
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
