"""Sphinx configuration for sb3-bdqn (MyST Markdown pages, autodoc for the API)."""

import os
import sys

sys.path.insert(0, os.path.abspath(".."))

from sb3_bdqn import __version__  # noqa: E402

project = "sb3-bdqn"
author = "sb3-bdqn developers"
copyright = "2026, sb3-bdqn developers"
version = release = __version__

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",
    "sphinx.ext.viewcode",
]
source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
myst_enable_extensions = ["colon_fence", "dollarmath"]
myst_heading_anchors = 3
exclude_patterns = ["_build"]
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_default_options = {"members": True, "show-inheritance": True}
# SB3 objects referenced in signatures and docstrings are documented elsewhere
nitpicky = False
suppress_warnings = ["myst.xref_missing"]

html_theme = "sphinx_rtd_theme"
html_title = f"sb3-bdqn {__version__}"
