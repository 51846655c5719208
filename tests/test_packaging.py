"""The wheel carries what a user's tools look for: the license and the typing marker."""

import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_wheel_has_the_license_and_py_typed(tmp_path):
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "-q",
            str(ROOT),
            "--no-deps",
            "-w",
            str(tmp_path),
        ],
        check=True,
    )
    (wheel,) = tmp_path.glob("sb3_ald-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert "sb3_ald/py.typed" in names
    assert any(name.endswith("/LICENSE") for name in names)
    assert "MIT License" in (ROOT / "LICENSE").read_text()
