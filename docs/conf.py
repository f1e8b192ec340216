"""Sphinx configuration of the ssprisk documentation site.

Build it with ``python -m sphinx -W -b html docs docs/_build/html`` (``pip install -e ".[docs]"``);
``tests/test_docs.py`` checks the built pages. The site is made of

* the Markdown guides of ``docs/`` (read by MyST, where the README and the tests link to them),
* the notebooks of ``notebooks/``, rendered by MyST-NB from their **stored outputs** and never
  executed here (``nb_execution_mode = "off"``): strict nbval already re-executes them in the test
  suite, so executing them again would double the cost and could not change what is shown;
* an API reference generated from the numpydoc docstrings (``api.rst``: autosummary writes one
  page per public name into ``docs/api/``, which is generated and git-ignored).

``docs/notebooks`` is a symbolic link to ``../notebooks``: the notebooks live once in git, at the
path nbval, the tests and the README use, and Sphinx reads them through the link (a build-time
copy would be a second, possibly stale, copy on disk for every build).
"""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# document the checkout this file belongs to, whichever ssprisk is installed
sys.path.insert(0, str(ROOT))

import ssprisk  # noqa: E402

project = "ssprisk"
author = "ssprisk developers"
copyright = "the ssprisk developers, GPL-3.0-or-later"
release = version = ssprisk.__version__

extensions = [
    "myst_nb",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "numpydoc",
]

source_suffix = {".rst": "restructuredtext", ".md": "myst-nb", ".ipynb": "myst-nb"}
root_doc = "index"
exclude_patterns = ["_build", "**.ipynb_checkpoints", "notebooks/sanitize.cfg"]
templates_path = ["_templates"]

# MyST: $...$ and $$...$$ maths in the notebooks' markdown, heading anchors for in-page links
myst_enable_extensions = ["dollarmath", "amsmath"]
myst_heading_anchors = 3

# MyST-NB: show what nbval checked, never re-execute
nb_execution_mode = "off"
nb_output_stderr = "show"

# API reference: one page per public name, members on the class pages (template in _templates/)
autosummary_generate = True
autosummary_imported_members = False
autosummary_ignore_module_all = False  # a subpackage's page lists its __all__
autodoc_typehints = "none"  # the docstrings' numpydoc Parameters sections carry the types
autodoc_default_options = {"member-order": "bysource"}
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False

html_theme = "pydata_sphinx_theme"
html_title = f"ssprisk {release}"
html_theme_options = {
    "navigation_with_keys": False,
    "show_toc_level": 2,
}
html_static_path: list[str] = []
