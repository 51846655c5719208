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


@pytest.mark.parametrize("results", ["IMaze-9-v0", "IMaze-9-v0-processes", "IMaze-9-v0-ray"])
def test_readme_shows_the_committed_comparison_tables(results):
    table = (ROOT / "experiments" / "results" / results / "table.md").read_text()
    readme = (ROOT / "README.md").read_text()
    assert all(line in readme for line in table.splitlines())
