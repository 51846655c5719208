"""`python -m sb3_ald.bench external`: the methods side by side on a public benchmark (tiny budget)."""

import json
import re
import sys
from pathlib import Path

import gymnasium as gym
import pytest

from sb3_ald.bench import external
from sb3_ald.bench.cli import main
from sb3_ald.paper_envs import machine

pytest.importorskip("rl_zoo3")
pytest.importorskip("sb3_contrib")


def test_external_trains_evaluates_tabulates_and_resumes(tmp_path, capsys):
    args = ["external", "--envs", "CartPoleNoVel-v1", "--seeds", "2", "--steps", "320"]
    args += ["--methods", "ald", "ald-ppo", "ppo_lstm", "--out", str(tmp_path)]
    main(args)
    first = capsys.readouterr().out
    table = (tmp_path / "external.md").read_text()
    for method in ("ALD", "ALD-PPO", "RecurrentPPO"):
        assert f"| CartPoleNoVel-v1 | {method} |" in table
    # which objective won for ALD, and by how much
    assert re.search(r"\| CartPoleNoVel-v1 \| [-\d.]+ \| [-\d.]+ \| (PPO|V-MPO|neither) \| [\d.]+ \|", table)
    runs = sorted((tmp_path / "runs").glob("*.json"))
    assert len(runs) == 6 and (tmp_path / "CartPoleNoVel-v1.png").stat().st_size > 0
    record = json.loads(runs[0].read_text())
    assert record["env_steps"] >= 320 and record["eval_deterministic"] > 0 and record["config"]["normalize"]
    assert record["machine"] == machine()  # wall-clock compares only within one machine
    main(args)  # everything is on disk with the same settings: nothing trains again
    second = capsys.readouterr().out
    assert first.count('"eval_deterministic"') == 6 and '"eval_deterministic"' not in second
    assert second.count("skipped") == 6 and (tmp_path / "external.md").read_text() == table
    (tmp_path / "runs" / "CartPoleNoVel-v1_ald_seed1.json").unlink()  # an unfinished run
    main([*args, "--report"])  # tabulates what is on disk; trains nothing
    assert '"eval_deterministic"' not in capsys.readouterr().out
    main_table = (tmp_path / "external.md").read_text().split("\n\n")[0]
    rows = [line.split(" | ") for line in main_table.splitlines()[2:]]
    assert {row[1]: row[3] for row in rows} == {"ALD": "1", "ALD-PPO": "2", "RecurrentPPO": "2"}


def test_external_names_the_extra_an_env_needs(monkeypatch):
    from sb3_ald.registry import register_envs

    monkeypatch.setitem(sys.modules, "popgym", None)  # what an install without popgym imports
    unregistered = {k: v for k, v in gym.registry.items() if not k.startswith("popgym")}
    monkeypatch.setattr(gym, "registry", unregistered)  # as before any test imported popgym
    with pytest.raises(ImportError, match=r"sb3-ald\[benchmarks\]"):
        register_envs("popgym-RepeatPreviousEasy-v0")


@pytest.mark.parametrize("method", ["ppo_lstm", "vmpo-lstm"])
def test_an_interrupted_run_goes_on_from_its_checkpoint(method, tmp_path, monkeypatch, capsys):
    from sb3_ald.bench import external

    save, written = external._Checkpoint._on_rollout_end, []

    def save_then_stop(self):  # the session ends right after the second checkpoint
        save(self)
        step = external._checkpoint_step(self.stem)
        if step is not None and step not in written:
            written.append(step)
        if len(written) == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(external._Checkpoint, "_on_rollout_end", save_then_stop)
    stem = tmp_path / "runs" / f"CartPoleNoVel-v1_{method}_seed0"
    with pytest.raises(KeyboardInterrupt):
        external.run(method, "CartPoleNoVel-v1", 0, 768, tmp_path, n_eval=2, checkpoint_every=128)
    saved = json.loads(external._checkpoint(stem, "json").read_text())
    assert not stem.with_suffix(".json").exists() and saved["rows"]
    at = saved["step"]  # the second checkpoint: the first one's files are gone
    names = {path.name.removeprefix(stem.name) for path in tmp_path.glob("runs/*checkpoint*")}
    assert names == {".checkpoint.json", f".checkpoint.{at}.zip", f".checkpoint.{at}.pkl"}  # VecNormalize
    monkeypatch.undo()
    record = external.run(method, "CartPoleNoVel-v1", 0, 768, tmp_path, n_eval=2, checkpoint_every=128)
    assert written[0] < at < 768 and f"resumed at {at} env steps" in capsys.readouterr().out
    assert record["env_steps"] >= 768 and record["wall_s"] > saved["wall_s"]
    rows = stem.with_suffix(".csv").read_text().splitlines()[1:]
    assert [float(x) for x in rows[0].split(",")] == saved["rows"][0] and len(rows) > len(saved["rows"])
    assert not list(tmp_path.glob("runs/*checkpoint*"))  # a finished run leaves no checkpoint


def test_every_committed_run_has_todays_settings_so_the_report_shows_it():
    """A preset entry that changes without its runs being redone would drop them from `--report`'s table."""
    runs = Path(external.__file__).resolve().parents[2] / "experiments" / "results" / "external" / "runs"
    records = [
        json.loads(p.read_text()) for p in runs.glob("*.json") if re.search(r"_seed\d+\.json$", p.name)
    ]
    assert records
    for record in records:
        today = {**external.settings(record["method"], record["env"]), "steps": record["config"]["steps"]}
        assert record["config"] == today, f"{record['env']} {record['method']} seed {record['seed']}"


def test_the_objectives_table_weighs_the_winner_against_seed_noise_worst_seed_and_cost():
    def record(method: str, seed: int, value: float, wall: float) -> dict:
        return {
            "env": "E-v0",
            "method": method,
            "seed": seed,
            "env_steps": 10,
            "eval_deterministic": value,
            "wall_s": wall,
        }

    records = [record("ald", 0, 1.0, 10.0), record("ald", 1, 3.0, 10.0)]
    records += [record("ald-ppo", 0, 4.0, 30.0), record("ald-ppo", 1, 0.0, 50.0)]
    row = external.table(records).splitlines()[-1]
    # means 2 and 2; population stds 1 and 2 over 2 seeds: sqrt(1/1 + 4/1); worst 1 and 0; 40 s / 10 s
    assert row == "| E-v0 | 2.00 | 2.00 | neither | 0.00 | 2.24 | 1.00 / 0.00 | 4.00 |"
    records[2]["eval_deterministic"] = 6.0  # PPO's mean 3
    assert "| PPO | 1.00 | " in external.table(records).splitlines()[-1]
