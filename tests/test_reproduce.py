"""experiments/reproduce.py runs every method and writes its CSVs, table and figures (tiny budget)."""

import csv
import importlib.util
import json
from pathlib import Path

import torch as th

ROOT = Path(__file__).resolve().parents[1]


def load_reproduce():
    spec = importlib.util.spec_from_file_location("reproduce", ROOT / "experiments" / "reproduce.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_reproduce_writes_curves_table_and_figures(tmp_path):
    reproduce = load_reproduce()
    threads = th.get_num_threads()
    try:
        reproduce.main(["--steps", "25000", "--seeds", "1", "--out", str(tmp_path)])
    finally:
        th.set_num_threads(threads)  # the CPU preset sets one thread per op
    for algo in reproduce.ALGOS:
        with open(tmp_path / f"{algo}_seed0.csv") as f:
            rows = list(csv.reader(f))
        assert rows[0] == ["env_steps", "wall_s", "return", "success"] and len(rows) > 1
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert {r["algo"] for r in summary["runs"]} == set(reproduce.ALGOS)
    assert all(r["actor_sps"] > 0 and 0 <= r["learner_idle"] <= 1 for r in summary["runs"])
    table = (tmp_path / "table.md").read_text()
    assert all(label in table for label in ("ALD", "LSTM", "GTrXL", "Asymm. AC"))
    assert (tmp_path / "comparison.png").stat().st_size > 0 and (tmp_path / "seeds.png").stat().st_size > 0


def test_reproduce_on_actor_processes_reports_the_pool_columns(tmp_path):
    reproduce = load_reproduce()
    threads = th.get_num_threads()
    try:
        args = "--algos ald vmpo-gtrxl --steps 3000 --seeds 1 --actors processes --n-actors 2 --time-limit 60"
        reproduce.main([*args.split(), "--out", str(tmp_path)])
    finally:
        th.set_num_threads(threads)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["actors"] == "processes" and summary["n_actors"] == 2
    for run in summary["runs"]:
        assert run["env_steps"] >= 3000 and run["actor_sps"] > 0 and run["env_sps"] > 0
        assert 0 <= run["learner_idle"] <= 1 and 0 <= run["learner_paced"] <= 1
    table = (tmp_path / "table.md").read_text()
    assert "learner waits for distillation" in table and "GTrXL" in table
