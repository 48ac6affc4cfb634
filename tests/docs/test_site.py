"""The documentation site: it builds with ``mkdocs build --strict`` (a broken link, a page left out
of the nav or a docstring mkdocstrings cannot read fails it), its API page lists every public name,
and no page reads like a lab notebook."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

pytest.importorskip("mkdocs", reason="the docs extra (pip install '.[docs]') is not installed")
pytest.importorskip("material", reason="mkdocs-material is not installed")
pytest.importorskip("mkdocstrings_handlers.python", reason="mkdocstrings-python is not installed")

# Words that belong to a project's bench notes, not to a reader's page. The benchmarks page
# (written by bench/run_all.py, with the machine it ran on) and the changelog (history) are the
# places where measurements and history live.
FORBIDDEN = re.compile(r"issue [0-9]|load average|load [0-9]|engineers|session", re.IGNORECASE)
EXEMPT = {"docs/benchmarks.md"}


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    out = tmp_path_factory.mktemp("site")
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")
    done = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-q", "-d", str(out)],
                          cwd=ROOT, capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, f"mkdocs build --strict failed:\n{done.stdout}\n{done.stderr}"
    return out


def test_site_builds_with_every_page(site):
    pages = sorted(p.relative_to(ROOT / "docs").with_suffix("") for p in (ROOT / "docs").glob("*.md"))
    missing = [str(p) for p in pages if not (site / p / "index.html").is_file() and str(p) != "index"]
    assert not missing, f"pages not built: {missing}"
    assert (site / "index.html").is_file()


def test_every_page_is_in_the_nav():
    import yaml

    class _Loader(yaml.SafeLoader):
        pass
    # mkdocs.yml may hold python tags (none today); ignore them rather than fail on them
    _Loader.add_multi_constructor("tag:yaml.org,2002:python/", lambda *a: None)
    nav = yaml.load((ROOT / "mkdocs.yml").read_text(encoding="utf-8"), Loader=_Loader)["nav"]

    def pages(entry):
        if isinstance(entry, str):
            return [entry]
        if isinstance(entry, dict):
            return [p for v in entry.values() for p in pages(v)]
        return [p for e in entry for p in pages(e)]
    listed = set(pages(nav))
    on_disk = {p.name for p in (ROOT / "docs").glob("*.md")}
    assert on_disk - listed == set(), f"docs pages missing from mkdocs.yml's nav: {on_disk - listed}"
    assert listed - on_disk == set()


def test_api_reference_lists_every_public_name(site):
    import generator

    html = (site / "api" / "index.html").read_text(encoding="utf-8")
    anchors = set(re.findall(r'id="generator\.([A-Za-z_0-9]+)"', html))
    missing = [name for name in generator.__all__ if name not in anchors]
    assert not missing, f"generator.__all__ names missing from the API reference: {missing}"
    # a function's entry carries its docstring, not only its name
    assert "Parameters" in html


def _reader_pages():
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
    return [p for p in pages if str(p.relative_to(ROOT)) not in EXEMPT]


def test_no_page_reads_like_a_lab_notebook():
    hits = []
    for page in _reader_pages():
        for number, line in enumerate(page.read_text(encoding="utf-8").splitlines(), 1):
            if FORBIDDEN.search(line):
                hits.append(f"{page.relative_to(ROOT)}:{number}: {line.strip()[:100]}")
    assert not hits, "lines that belong to benchmarks.md or CHANGELOG.md:\n" + "\n".join(hits)


def test_the_wording_check_catches_what_it_is_for():
    for line in ("as issue 16 does", "at load average 1.2", "at load 4", "four Engineers", "a Session"):
        assert FORBIDDEN.search(line), line
    for line in ("the load on the actuator", "a reissued 3 m step"):
        assert not FORBIDDEN.search(line), line


def test_readme_is_short():
    lines = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    assert len(lines) <= 200, f"README.md has {len(lines)} lines (at most 200)"


def test_every_page_an_error_names_exists():
    from generator.errors import DOC_PAGES, see_docs

    for topic, page in DOC_PAGES.items():
        assert (ROOT / page).is_file(), f"{topic}: {page} is not a docs page"
        assert see_docs("x", topic) == f"x (see {page})"
