"""Sphinx configuration: `sphinx-build -W -b html docs docs/_build/html` (CI builds it, -W as errors)."""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sb3_ald.version import __version__  # noqa: E402

project = "sb3-ald"
author = "sb3-ald developers"
copyright = "2026, sb3-ald developers"
version = release = __version__

extensions = ["sphinx.ext.autodoc", "sphinx.ext.viewcode", "sphinx.ext.intersphinx", "myst_parser"]
# the guide and results pages are Markdown (MyST), moved from the README
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
myst_heading_anchors = 3  # [text](page.md#a-heading) links, as on GitHub
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_default_options = {"show-inheritance": True}
intersphinx_mapping = {}  # offline builds: no inventories fetched
exclude_patterns = ["_build"]
html_theme = "alabaster"
html_static_path: list[str] = []
suppress_warnings = ["ref.python"]  # SB3's and torch's types are not documented here
