"""mkdocs hook: show a jupytext MyST notebook (docs/tutorial.md) as a page.

A notebook's code cells are fences of the form ```` ```{code-cell} python3 ````, which jupytext
executes and Markdown does not know; this hook turns them into plain ```` ```python ```` fences
before the page is rendered, so the page and the notebook are one file.
"""

import re

_CELL = re.compile(r"^```\{code-cell\}[ \t]*(?:ipython3|python3?)?[ \t]*$", re.MULTILINE)


def on_page_markdown(markdown, page, config, files):  # noqa: ARG001 (mkdocs hook signature)
    return _CELL.sub("```python", markdown)
