"""mkdocs hook: expand the API page's ``::: generator`` into one entry per name of ``generator.__all__``.

The package imports its public names lazily (``generator.__getattr__``), so a static reader such as
griffe sees ``__all__`` but not where each name lives. This hook imports the package, asks every
public object for its defining module and writes one mkdocstrings directive per function or class
(documented from its docstring) and one small table row per constant (its value), so the page
lists exactly ``__all__``: a name added there appears here without an edit.
"""

import importlib
import inspect
import sys
from pathlib import Path

_ROOT = Path(__file__).resolve().parents[2]
_MARKER = "::: generator"


def _entry(package, name):
    """Markdown for one public name: a mkdocstrings directive, or None for a plain value."""
    obj = getattr(package, name)
    if inspect.isfunction(obj) or inspect.isclass(obj):
        module = obj.__module__
        qualname = obj.__qualname__
        return (f"::: {module}.{qualname}\n    options:\n      show_root_heading: true\n"
                f"      show_root_full_path: false\n      heading_level: 3\n")
    return None


def _constant_row(package, name):
    value = getattr(package, name)
    text = repr(value)
    if len(text) > 90:
        text = text[:87] + "..."
    text = text.replace("|", "\\|")
    return f"| <span id=\"generator.{name}\"></span>`{name}` | `{type(value).__name__}` | `{text}` |"


def on_page_markdown(markdown, page, config, files):  # noqa: ARG001 (mkdocs hook signature)
    if _MARKER + "\n" not in markdown + "\n":
        return markdown
    if str(_ROOT) not in sys.path:
        sys.path.insert(0, str(_ROOT))
    package = importlib.import_module("generator")
    blocks, rows = [], []
    for name in package.__all__:
        entry = _entry(package, name)
        if entry is None:
            rows.append(_constant_row(package, name))
        else:
            blocks.append(f'<span id="generator.{name}"></span>\n\n{entry}')
    parts = ["## Functions and classes\n", "\n".join(blocks)]
    if rows:
        parts += ["\n## Constants\n", "| name | type | value |", "|---|---|---|", "\n".join(rows)]
    head = "::: generator\n    options:\n      members: false\n      show_root_heading: false\n"
    return markdown.replace(_MARKER, head + "\n" + "\n".join(parts), 1)
