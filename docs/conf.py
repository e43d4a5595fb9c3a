"""Sphinx configuration of the robustgame documentation.

Built offline (no intersphinx, no downloads) with ``make docs``, which runs
``python -m sphinx -W --keep-going -b html docs docs/_build/html``: any warning fails the build.
Pages are reStructuredText; the one Markdown page (``reproduction.md``, written by the
experiment runner's reproduction) is read with myst-parser when it is installed, and shown
as preformatted text otherwise (see :func:`_markdown_fallback`), so the build never depends
on it.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the package is installed editable by `make docs`; this covers a bare checkout
sys.path.insert(0, str(Path(__file__).resolve().parent / "_ext"))
os.environ.setdefault("MPLBACKEND", "Agg")

import robustgame  # noqa: E402

project = "robustgame"
author = "robustgame developers"
copyright = "2026, robustgame developers"
release = robustgame.__version__
version = ".".join(release.split(".")[:2])

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",  # the docstrings use Google style (Args:, Returns:, Raises:)
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "sphinx_gallery.gen_gallery",
    "plain_math",  # docs/_ext: |α| and friends in docstrings are text, not substitutions
]

try:  # only for docs/reproduction.md; every other page is reStructuredText
    import myst_parser  # noqa: F401

    extensions.append("myst_parser")
    HAVE_MYST = True
except ImportError:
    extensions.append("markdown_fallback")
    HAVE_MYST = False

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store", "auto_examples/*.ipynb", "auto_examples/*.py",
                    "auto_examples/*.zip", "auto_examples/*.json", "auto_examples/*.md5"]
templates_path = ["_templates"]
default_role = "code"  # `x` in a docstring is inline code, never an unresolved reference
nitpicky = False

# -- autodoc ---------------------------------------------------------------------------------
autodoc_default_options = {
    "members": True,
    "show-inheritance": True,
    "member-order": "bysource",
}
autodoc_typehints = "description"
autodoc_typehints_description_target = "documented_params"
autodoc_class_signature = "mixed"
autoclass_content = "class"
autodoc_mock_imports: list[str] = []
autosummary_generate = True
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_rtype = False
napoleon_attr_annotations = True
# torch's and tensordict's own docstrings are not ours to fix; don't pull them in through
# inherited members
autodoc_inherit_docstrings = False

# -- myst (reproduction.md only) -------------------------------------------------------------
myst_enable_extensions = ["dollarmath", "amsmath"]
myst_heading_anchors = 3
suppress_warnings = ["myst.header"]  # the runner's page may start at "##"

# -- the gallery -----------------------------------------------------------------------------
sphinx_gallery_conf = {
    "examples_dirs": str(ROOT / "examples"),
    "gallery_dirs": "auto_examples",
    "filename_pattern": r"/\d\d_",  # run (not only render) every numbered example
    "ignore_pattern": r"__init__\.py|conftest\.py|_common\.py",
    "within_subsection_order": "FileNameSortKey",
    "download_all_examples": False,
    "remove_config_comments": True,
    "abort_on_example_error": True,
    "backreferences_dir": None,
    "show_memory": False,
    "capture_repr": ("_repr_html_", "__repr__"),
    "min_reported_time": 10**9,  # timings depend on the machine; don't print them
    "write_computation_times": False,
    "reset_modules": ("matplotlib",),
    "plot_gallery": "True",
}

# -- HTML ------------------------------------------------------------------------------------
html_theme = "alabaster"
html_title = f"robustgame {release}"
html_static_path: list[str] = []
html_theme_options = {
    "description": "Robust forecasting for control: a zero-sum game with a differentiable MPC in the loss.",
    "fixed_sidebar": True,
    "page_width": "1100px",
    "sidebar_width": "240px",
}
html_sidebars = {"**": ["about.html", "navigation.html", "relations.html", "searchbox.html"]}
html_show_sourcelink = False


# -- pages other parts of the project write --------------------------------------------------
#: ``reproduction`` (the runner's reproduction of the paper) and ``sweeps`` (the sweep
#: command) are written alongside their code; the index lists each one that exists, so a
#: checkout without one still builds without a warning.
OPTIONAL_PAGES = ("reproduction", "sweeps")


def _drop_missing_optional_pages(app, docname, source):
    srcdir = Path(app.srcdir)
    missing = [p for p in OPTIONAL_PAGES if not any((srcdir / f"{p}{ext}").exists() for ext in (".rst", ".md"))]
    if not missing:
        return
    text = source[0]
    for m in missing:
        if docname == "index":  # its toctree entry and its line in the list of pages
            text = "\n".join(l for l in text.splitlines() if l.strip() != m and f":doc:`{m}`" not in l)
        for ref in (f":doc:`{m}`", f":doc:`/{m}`"):
            text = text.replace(ref, f"the {m} page")
    source[0] = text


def setup(app):
    app.connect("source-read", _drop_missing_optional_pages)
