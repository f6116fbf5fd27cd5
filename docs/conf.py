"""Sphinx configuration of the repose documentation (built by .ci/run, warnings as errors).

Built from what exists: the README's manual parts (included, not copied), the study-file keys
of every protocol (generated at build time from ``workflows.study.schema``, the rows of
``repose validate --schema``), the API of ``engine`` (its ``__all__``) and of the workflow
stages (their docstrings, Google style, read by napoleon).

    sphinx-build -W --keep-going -b html docs docs/_build/html
"""

from __future__ import annotations

import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
REPO = DOCS.parent
sys.path.insert(0, str(REPO))  # the checkout's engine and workflows, installed or not

import engine  # noqa: E402
from workflows import protocols  # noqa: E402
from workflows.study.schema import describe_schema  # noqa: E402

project = "repose"
author = "the repose authors"
release = version = "0.1.0"

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "myst_parser",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
templates_path = ["_templates"]
exclude_patterns = ["_build"]
root_doc = "index"

# Google-style docstrings (style.md §5.2), nothing else
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_rtype = False
napoleon_attr_annotations = True
# Attributes: sections as fields of the class, not attribute entries that would repeat the
# members autodoc documents (a NamedTuple's or dataclass's fields)
napoleon_use_ivar = True

autosummary_generate = True
autosummary_ignore_module_all = False  # a module's members are its __all__ where it has one
autodoc_default_options = {"members": True, "member-order": "bysource"}
autodoc_typehints = "description"
autodoc_typehints_format = "short"
autodoc_typehints_description_target = "documented"  # no bare "Parameters" list of a dataclass
autodoc_preserve_defaults = True  # engine.params.param(...) defaults as written, not repr'd
# no intersphinx: CI and the machines reach no documentation server; references to numpy,
# xarray, ... stay plain text (so nitpicky stays off)

myst_heading_anchors = 3  # the README's in-page links (#what-survives-what)
suppress_warnings: list[str] = []

smartquotes = False  # a key's default "aqs" is copied into TOML as it is shown
html_theme = "alabaster"
html_title = "repose"
html_static_path: list[str] = []

GENERATED = DOCS / "_generated"


def _rst_text(text: str) -> str:
    """Plain text in a reST table cell: every inline-markup character escaped."""
    for ch in "\\*`_|":
        text = text.replace(ch, "\\" + ch)
    return text


def write_study_keys() -> None:
    """One page per protocol of ``workflows.protocols.PROTOCOLS``: the study keys, grouped by
    table, as ``repose validate --schema PROTOCOL`` prints them."""
    out = GENERATED / "keys"
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("*.rst"):
        old.unlink()
    for name in protocols.NAMES:
        proto = protocols.get(name)
        lines = [f"``{name}`` studies", "=" * (len(name) + 12), "",
                 f"{_rst_text(proto.description[0].upper() + proto.description[1:])}. "
                 f"Every key a study file with ``protocol = \"{name}\"`` may hold, with its "
                 f"type, default and units (``repose validate --schema {name}``); a key of "
                 "[grid] makes it an axis.", ""]
        tables: dict[str, list[tuple[str, str, str, str]]] = {}
        for row in describe_schema(name):
            tables.setdefault(row[0].split(".", 1)[0], []).append(row)
        for table, rows in tables.items():
            title = f"[{table}]"
            lines += [title, "-" * len(title), "", ".. list-table::", "   :header-rows: 1",
                      "   :widths: 30 25 15 30", "",
                      "   * - key", "     - type", "     - default", "     - description"]
            for key, kind, default, doc in rows:
                lines += [f"   * - ``{key}``", f"     - {_rst_text(kind)}",
                          # '(required)', '(not set)' are words; a value is shown as TOML has it
                          f"     - {default}" if default.startswith("(") else
                          f"     - ``{default}``",
                          f"     - {_rst_text(doc)}"]
            lines.append("")
        (out / f"{name}.rst").write_text("\n".join(lines), encoding="utf-8")


def check_engine_api(app, env) -> None:
    """Every name of ``engine.__all__`` is documented (a warning otherwise: -W fails)."""
    documented = set(env.get_domain("py").objects)
    missing = [n for n in engine.__all__ if f"engine.{n}" not in documented]
    if missing:
        from sphinx.util import logging

        logging.getLogger(__name__).warning(
            "engine.__all__ names without documentation: %s", ", ".join(missing))


def drop_type_docstrings(app, what, name, obj, options, lines) -> None:
    """A constant (``engine.METHODS``, a tuple) has no docstring of its own: Python hands out
    its type's ("Built-in immutable sequence…"); show its value alone."""
    if what == "data" and lines and getattr(type(obj), "__doc__", None) == obj.__doc__:
        lines.clear()


def setup(app) -> None:
    write_study_keys()
    app.connect("autodoc-process-docstring", drop_type_docstrings)
    app.connect("env-check-consistency", check_engine_api)
