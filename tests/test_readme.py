"""The README's two commands are the contract: CI must run exactly the test command it shows."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def readme_commands() -> list[str]:
    """The README's install-and-run commands (its other shell blocks run things already installed)."""
    blocks = re.findall(r"```bash\n(.+?)\n```", (ROOT / "README.md").read_text())
    return [b for b in blocks if b.startswith("pip install")]


def test_readme_has_an_install_and_run_and_a_test_command():
    commands = readme_commands()
    assert len(commands) == 2
    assert all(c.startswith("pip install torch==2.13.0 && pip install -e ") for c in commands)
    assert "python -m sb3_ald" in commands[0]


def test_ci_runs_exactly_the_readme_test_command():
    test_command = readme_commands()[1]
    assert "pytest" in test_command and "ruff check" in test_command
    assert test_command in (ROOT / ".ci" / "run").read_text().splitlines()


def test_readme_pictures_exist():
    for picture in re.findall(r"\]\((envs/images/[^)]+\.png)\)", (ROOT / "README.md").read_text()):
        assert (ROOT / picture).is_file(), picture


def committed_tables() -> list[str]:
    """Every table experiments/reproduce.py wrote (its folders hold a summary.json)."""
    results = ROOT / "experiments" / "results"
    return sorted(
        str(p.relative_to(results)) for p in results.glob("*/*.md") if (p.parent / "summary.json").exists()
    )


def test_the_figures_tables_are_all_checked():
    tables = committed_tables()
    folders = ("IMaze-9-v0", "IMaze-9-v0-processes", "IMaze-9-v0-ray", "IMaze-15-v0", "IMaze-15-v0-processes")
    for figure in (*folders, "MetaFetch-4-v0"):
        assert f"{figure}/table.md" in tables
    for ablation in ("value_distillation", "dprl", "hogwild"):
        assert f"IMaze-15-v0/{ablation}.md" in tables
    assert "IMaze-9-v0/lag.md" in tables


@pytest.mark.parametrize("results", committed_tables())
def test_readme_shows_the_committed_tables(results):
    table = (ROOT / "experiments" / "results" / results).read_text()
    readme = (ROOT / "README.md").read_text()
    assert all(line in readme for line in table.splitlines())


def test_readme_shows_the_committed_claims_and_they_are_current():
    """claims.md is what experiments/claims.py makes of the committed runs, and the README shows it."""
    import importlib.util
    import sys

    spec = importlib.util.spec_from_file_location("claims", ROOT / "experiments" / "claims.py")
    claims = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = claims
    spec.loader.exec_module(claims)
    committed = (ROOT / "experiments" / "results" / "claims.md").read_text()
    assert claims.markdown(claims.claims(ROOT / "experiments" / "results")) == committed
    readme = (ROOT / "README.md").read_text()
    assert all(line in readme for line in committed.splitlines())


def test_readme_shows_the_external_benchmark_table_of_the_committed_runs():
    """external.md is `bench external --report`'s table of every committed run, and the README shows it."""
    import json

    from sb3_ald.external import table

    results = ROOT / "experiments" / "results" / "external"
    committed = (results / "external.md").read_text()
    envs = list(dict.fromkeys(line.split(" | ")[0].lstrip("| ") for line in committed.splitlines()[2:]))
    runs = sorted(p for p in (results / "runs").glob("*.json") if re.search(r"_seed\d+\.json$", p.name))
    records = [json.loads(p.read_text()) for p in runs]  # not a checkpoint of an unfinished run
    assert {r["env"] for r in records} == set(envs)
    records.sort(key=lambda r: envs.index(r["env"]))
    assert table(records) == committed
    readme = (ROOT / "README.md").read_text()
    assert all(line in readme for line in committed.splitlines())
