"""The Sphinx site builds with warnings as errors, and documents every constructor argument."""

import inspect
import subprocess
import sys
from importlib.util import find_spec
from pathlib import Path

import pytest

from sb3_ald import ALD, VMPO

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.skipif(find_spec("sphinx") is None, reason="needs sphinx (the test extra has it)")
def test_the_docs_build_without_warnings(tmp_path):
    done = subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "-q", "-b", "html", str(ROOT / "docs"), str(tmp_path)],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert (tmp_path / "modules" / "ald.html").is_file()


@pytest.mark.parametrize("algo", [VMPO, ALD])
def test_every_argument_is_in_the_signature_and_the_docstring(algo):
    parameters = inspect.signature(algo.__init__).parameters
    assert not any(p.kind is p.VAR_KEYWORD for p in parameters.values()), "no **kwargs hiding arguments"
    documented = algo.__doc__ + (VMPO.__doc__ if algo is ALD else "")
    for name in parameters:
        if name not in ("self", "_init_setup_model"):
            assert f":param {name}:" in documented, name


def test_vmpo_arguments_are_vmpos_keyword_arguments_with_their_types():
    """ALD declares VMPO's arguments once, as a TypedDict that IDEs read through Unpack; it is VMPO's list."""
    from typing import get_type_hints

    from sb3_ald.vmpo import VMPOArguments

    vmpo = inspect.signature(VMPO.__init__).parameters
    own = {name for name in vmpo if name not in ("self", "policy", "env", "_init_setup_model")}
    assert set(VMPOArguments.__annotations__) == own
    hints = get_type_hints(VMPO.__init__)
    assert get_type_hints(VMPOArguments) == {name: hints[name] for name in own}


def test_ald_takes_every_vmpo_argument_with_the_same_default():
    ald, vmpo = inspect.signature(ALD.__init__).parameters, inspect.signature(VMPO.__init__).parameters
    for name, parameter in vmpo.items():
        assert name in ald, name
        if name not in ("policy", "env"):  # ALD defaults them to its LSTM actor and no env
            assert ald[name].default == parameter.default, name
