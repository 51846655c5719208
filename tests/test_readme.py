"""The README's two commands are the contract: CI must run exactly the test command it shows."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def readme_commands() -> list[str]:
    return re.findall(r"```bash\n(.+?)\n```", (ROOT / "README.md").read_text())


def test_readme_has_an_install_and_run_and_a_test_command():
    commands = readme_commands()
    assert len(commands) == 2
    assert all(c.startswith("pip install torch==2.13.0 && pip install -e ") for c in commands)


def test_ci_runs_exactly_the_readme_test_command():
    test_command = readme_commands()[1]
    assert "pytest" in test_command and "ruff check" in test_command
    assert test_command in (ROOT / ".ci" / "run").read_text().splitlines()


def test_readme_pictures_exist():
    for picture in re.findall(r"\]\((envs/images/[^)]+\.png)\)", (ROOT / "README.md").read_text()):
        assert (ROOT / picture).is_file(), picture
