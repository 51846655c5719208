"""experiments/reproduce.py runs every method and writes its CSVs, table and figures (tiny budget)."""

import csv
import json

import pytest
import torch as th
from helpers import load_experiment


def test_reproduce_writes_curves_table_and_figures(tmp_path):
    reproduce = load_experiment("reproduce")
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
    reproduce = load_experiment("reproduce")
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


@pytest.mark.slow
def test_every_figure_runs_end_to_end_and_a_rerun_resumes(tmp_path, capsys):
    reproduce = load_experiment("reproduce")
    threads = th.get_num_threads()
    tiny = ["--steps", "3000", "--seeds", "1", "--out", str(tmp_path)]
    try:
        reproduce.main(["--figure", "all", *tiny])
        first = capsys.readouterr().out
        stamps = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*_seed0.csv")}
        reproduce.main(["--figure", "all", *tiny])
        second = capsys.readouterr().out
        reproduce.main(["--figure", "4", *tiny, "--patience", "1"])
        changed = capsys.readouterr().out
    finally:
        th.set_num_threads(threads)
    for figure in ("4", "5", "6", "3"):
        assert f"figure {figure}: " in first
    imaze15 = tmp_path / "IMaze-15-v0"
    for name in ("table", "value_distillation", "dprl", "hogwild"):
        assert (imaze15 / f"{name}.md").exists()
    for image in ("comparison", "seeds", "value_distillation", "dprl_seeds", "hogwild"):
        assert (imaze15 / f"{image}.png").stat().st_size > 0
    # A setting equal to another (alpha_V 0, the file's; DpRL 2 at alpha_V 0.1; N_D 1 at DpRL 5) is its run.
    runs = {p.stem for p in imaze15.glob("*_seed0.json")}
    assert runs == {
        *(f"{a}_seed0" for a in reproduce.ALGOS),
        *(
            f"ald-{s}_seed0"
            for s in ("value0.1", "value1", "dprl1", "dprl5", "dprl10", "dprl5-nd2", "dprl5-nd4")
        ),
    }
    hogwild = (imaze15 / "hogwild.md").read_text()
    assert all(f"| N_D {n} |" in hogwild for n in (1, 2, 4))
    budget = (tmp_path / "MetaFetch-4-v0" / "table.md").read_text()
    assert "mean return at the end" in budget and "Asymm. AC" in budget
    summary = json.loads((imaze15 / "summary.json").read_text())
    assert len(summary["runs"]) == len(runs) and all(
        r["config"]["env"] == "IMaze-15-v0" for r in summary["runs"]
    )
    # The rerun trains nothing; changed settings train again.
    assert '"env_steps"' in first and '"env_steps"' not in second and "skipped" in second
    assert all(stamps[p] == p.stat().st_mtime_ns for p in stamps if "IMaze-9" not in str(p))
    assert "settings changed" in changed and '"env_steps"' in changed
