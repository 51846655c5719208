"""The wheel works on its own: installed with its dependencies into a venv that sees nothing of this one,
outside the checkout, next to a user's own `envs` package; the rl-zoo3 commands once `[zoo]` is added."""

import os
import re
import subprocess
import sys
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: what the README's first command installs before the package (a CPU build, from the local cache in CI)
TORCH = "torch==2.13.0"
#: what an ImportError for a missing rl-zoo3 must name, so that the user knows what to install
ZOO_EXTRA = "sb3-ald[zoo]"

# one venv and three pip installs (torch, the wheel's dependencies, then rl-zoo3's) happen inside the
# tests that first ask for them; each subprocess has its own deadline below this one
pytestmark = pytest.mark.timeout(900)


@dataclass
class Venv:
    """A user's venv and project directory (outside the checkout, with the user's own `envs` package)."""

    python: Path
    work: Path
    env: dict[str, str]  # this process's environment, less whatever would point into this venv
    zoo: bool = False  # whether `[zoo]` is installed yet


def call(cmd: list[str], what: str, timeout: float, **kwargs: Any) -> subprocess.CompletedProcess:
    """`cmd`'s result, or a test failure naming `what` once it runs past `timeout` seconds."""
    try:
        return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **kwargs)
    except subprocess.TimeoutExpired:
        pytest.fail(f"{what} did not finish in {timeout} s: {' '.join(cmd)}")


def checked(cmd: list[str], what: str, timeout: float, **kwargs: Any) -> subprocess.CompletedProcess:
    done = call(cmd, what, timeout, **kwargs)
    assert done.returncode == 0, (
        f"{what} failed ({done.returncode}):\n{done.stdout[-2000:]}{done.stderr[-3000:]}"
    )
    return done


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("wheel")
    cmd = [sys.executable, "-m", "pip", "wheel", "-q", str(ROOT), "--no-deps", "-w", str(folder)]
    checked(cmd, "building the wheel", timeout=300)
    (built,) = folder.glob("sb3_ald-*.whl")
    return built


@pytest.fixture(scope="module")
def installed(wheel: Path, tmp_path_factory: pytest.TempPathFactory) -> Venv:
    """The README's base install, from the wheel: a fresh venv (its own pip, no system site-packages, no
    path line to this venv), `torch==2.13.0`, then the wheel with the dependencies it declares. What they
    miss shows here, where this venv's rl-zoo3 (the `[test]` extra) would have hidden it."""
    home = tmp_path_factory.mktemp("user")
    checked([sys.executable, "-m", "venv", str(home / "venv")], "creating the venv", timeout=120)
    bin_dir = home / "venv" / "bin"
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH", "PYTHONHOME")}
    env.update(PYTHONNOUSERSITE="1", PATH=os.pathsep.join([str(bin_dir), env.get("PATH", "")]))
    python = bin_dir / "python"
    checked([str(python), "-m", "pip", "install", "-q", TORCH], f"pip install {TORCH}", timeout=300, env=env)
    checked(
        [str(python), "-m", "pip", "install", "-q", str(wheel)], "pip install <wheel>", timeout=300, env=env
    )
    work = home / "project"
    (work / "envs").mkdir(parents=True)
    (work / "envs" / "__init__.py").write_text("USERS_OWN = True\n")  # common in RL projects
    return Venv(python, work, env)


@pytest.fixture
def base(installed: Venv) -> Venv:
    """The base install, for the tests that need rl-zoo3 to be absent (checked before each one)."""
    assert not installed.zoo, "the zoo extra is already in this module's venv: run its tests in file order"
    return installed


@pytest.fixture(scope="module")
def zoo_installed(installed: Venv, wheel: Path) -> Venv:
    """The same venv with the wheel's `[zoo]` extra added: the base-install tests come before it in the file,
    and `base` fails them if it came first (one venv costs less than a second torch install)."""
    checked(
        [str(installed.python), "-m", "pip", "install", "-q", f"{wheel}[zoo]"],
        "pip install <wheel>[zoo]",
        timeout=300,
        env=installed.env,
    )
    installed.zoo = True
    return installed


def python(venv: Venv, *args: str) -> subprocess.CompletedProcess:
    """`python *args` in the user's project directory, with the user's venv."""
    return call(
        [str(venv.python), *args], f"python {' '.join(args)}", timeout=600, cwd=venv.work, env=venv.env
    )


def run(venv: Venv, *args: str, code: int = 0) -> str:
    done = python(venv, *args)
    assert done.returncode == code, done.stderr[-3000:]
    return done.stdout


def assert_names_the_zoo_extra(done: subprocess.CompletedProcess) -> None:
    """It failed with an ImportError that says what to install, not with a bare missing module."""
    last = done.stderr.strip().splitlines()[-1] if done.stderr.strip() else ""
    assert done.returncode != 0, done.stdout[-2000:]
    assert re.match(r"(ImportError|ModuleNotFoundError): ", last) and ZOO_EXTRA in last, done.stderr[-3000:]


def test_the_wheel_has_the_license_py_typed_and_presets(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    assert "sb3_ald/py.typed" in names
    assert {"sb3_ald/presets/ald.yml", "sb3_ald/presets/ald_cpu.yml", "sb3_ald/presets/vmpo.yml"} <= set(
        names
    )
    assert any(name.endswith("/LICENSE") for name in names)
    (metadata,) = [name for name in names if name.endswith(".dist-info/METADATA")]
    text = zipfile.ZipFile(wheel).read(metadata).decode()
    assert "Project-URL: Paper, https://arxiv.org/abs/2104.01655" in text
    assert "MIT License" in (ROOT / "LICENSE").read_text()


@pytest.mark.slow
def test_the_venv_sees_nothing_of_this_one(base):
    out = run(
        base,
        "-c",
        "import importlib.util, sys; print(sys.path); "
        "print([m for m in ('pytest', 'rl_zoo3') if importlib.util.find_spec(m)])",
    )
    path, found = out.splitlines()
    assert sys.prefix not in path and str(ROOT) not in path and found == "[]", out


@pytest.mark.slow
def test_the_installed_package_is_the_wheel_and_registers_the_envs_next_to_a_users_envs(base):
    out = run(
        base,
        "-c",
        "import sb3_ald, envs, gymnasium as gym; gym.make('IMaze-9-v0'); "
        "print(sb3_ald.__file__, envs.USERS_OWN)",
    )
    assert "site-packages" in out and str(ROOT) not in out and "True" in out


@pytest.mark.slow
def test_the_main_job_runs_from_the_wheel(base):
    # 640 env steps cannot reach 0.9 success: the job says so, and exits with 1
    out = run(base, "-m", "sb3_ald", "--max-steps", "640", "--n-envs", "2", "--eval-episodes", "1", code=1)
    assert "did NOT reach" in out and "The deployed actor (numpy, no torch) succeeded in" in out


@pytest.mark.slow
@pytest.mark.parametrize(
    "command",
    [("sb3_ald.train", "--help"), ("sb3_ald.enjoy",), ("sb3_ald.record_video",)],
    ids=lambda command: command[0],
)
def test_the_rl_zoo3_commands_name_the_zoo_extra_without_it(base, command):
    assert_names_the_zoo_extra(python(base, "-m", *command))


@pytest.mark.slow
def test_a_preset_for_an_rl_zoo3_env_names_the_zoo_extra_without_it(base):
    done = python(base, "-c", "from sb3_ald import ALD; ALD.from_preset('cpu', 'CartPoleNoVel-v1')")
    assert_names_the_zoo_extra(done)


@pytest.mark.slow
def test_the_rl_zoo3_trainer_finds_the_presets_without_conf(zoo_installed):
    assert "--algo" in run(zoo_installed, "-m", "sb3_ald.train", "--help")
    run(
        zoo_installed,
        "-m",
        "sb3_ald.train",
        "--algo",
        "ald",
        "--env",
        "IMaze-9-v0",
        "-n",
        "640",
        "--seed",
        "0",
    )
    assert any((zoo_installed.work / "logs" / "ald").glob("IMaze-9-v0_*/IMaze-9-v0/config.yml"))
