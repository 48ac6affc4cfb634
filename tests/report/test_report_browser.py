"""report.html in a real browser: Debian's chromium driven by Playwright (its own browser download
is not used). The page loads with no console error and no network request, every image decodes,
the gamma and verdicts shown equal the files, the tabs work, and a screenshot is written."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from generator.experiment.runner import checks_state
from generator.report.page import REPORT_NAME

CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]


def _chromium() -> str:
    path = shutil.which("chromium")
    if path is None:
        pytest.skip("chromium is not installed (Debian: apt-get install chromium; .ci/run does)")
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        pytest.skip("playwright is not installed (pip install playwright; the test extra has it)")
    return path


@pytest.fixture
def browser_page(tmp_path):
    from playwright.sync_api import sync_playwright

    executable = _chromium()
    with sync_playwright() as pw:
        context = pw.chromium.launch_persistent_context(
            str(tmp_path / "profile"), executable_path=executable, headless=True,
            args=CHROMIUM_ARGS, viewport={"width": 1280, "height": 900})
        try:
            yield context.new_page()
        finally:
            context.close()


def _open(page, path: Path):
    """Load the page; return the console errors and the requests other than the page itself."""
    errors, requests = [], []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    url = path.resolve().as_uri()
    page.on("request", lambda r: requests.append(r.url)
            if r.url != url and not r.url.startswith("data:") else None)
    page.goto(url, wait_until="load")
    return errors, requests


def _images_decoded(page) -> list[dict]:
    return page.eval_on_selector_all(
        "img", "els => els.map(e => ({alt: e.alt, ok: e.complete && e.naturalWidth > 0}))")


@pytest.mark.slow
def test_generate_report_in_chromium(generated, browser_page, tmp_path):
    page = browser_page
    errors, requests = _open(page, generated / REPORT_NAME)
    assert errors == [] and requests == []
    tabs = page.eval_on_selector_all("nav button", "els => els.map(e => e.dataset.tab)")
    controllers = {json.loads(p.read_text())["design"]: json.loads(p.read_text())
                   for p in generated.glob("*_controller.json")}
    assert tabs[:2] == ["summary", "model"] and "experiment" in tabs
    assert len([t for t in tabs if t.startswith("design-")]) == len(controllers)
    shots = []
    for tab in tabs:
        page.click(f"nav button[data-tab='{tab}']")
        shown = page.eval_on_selector_all(
            "section.tab", "els => els.filter(e => !e.hidden && e.offsetHeight > 0)"
                           ".map(e => e.dataset.section)")
        assert shown and set(shown) == {tab}
        imgs = page.eval_on_selector_all(
            f"section[data-section='{tab}'] img",
            "els => els.map(e => ({alt: e.alt, ok: e.complete && e.naturalWidth > 0}))")
        assert all(i["ok"] for i in imgs), imgs
        shot = tmp_path / f"report_{tab}.png"
        page.screenshot(path=str(shot), full_page=True)
        assert shot.stat().st_size > 10_000
        shots.append(shot)
    assert all(i["ok"] for i in _images_decoded(page))
    # gamma and the verdicts as the files hold them
    for design, data in controllers.items():
        page.click(f"nav button[data-tab='design-{data['model']}-{design}']")
        shown = page.inner_text(f"[data-gamma='{design}']")
        assert float(shown) == pytest.approx(data["gamma"], rel=5e-6)
        states = page.eval_on_selector_all(
            f"table.verification[data-design='{design}'] td[data-check-state]",
            "els => els.map(e => e.innerText)")
        assert states == [c["state"].replace("fail", "FAIL") for c in data["verification"]["checks"]]
    summary = json.loads((generated / "experiment" / "summary.json").read_text())
    page.click("nav button[data-tab='experiment']")
    for run in summary["runs"]:
        name = f"{run['design']}_{run.get('case') or 'd%g' % run['disturbance_N']}"
        expected = checks_state(run) if run.get("complete") else "FAIL"
        assert page.inner_text(f"[data-checks-state='{name}']") == expected
    for name, value in (summary.get("claim") or {}).get("verdicts", {}).items():
        assert page.inner_text(f"[data-verdict='{name}']") == ("yes" if value else "NO")
    print(f"screenshots: {', '.join(str(s) for s in shots)}")


@pytest.mark.slow
def test_campaign_report_in_chromium(campaigned, browser_page, tmp_path):
    page = browser_page
    errors, requests = _open(page, campaigned / REPORT_NAME)
    assert errors == [] and requests == []
    assert all(i["ok"] for i in _images_decoded(page))
    summary = json.loads((campaigned / "summary.json").read_text())
    page.click("nav button[data-tab='campaign']")
    assert page.is_visible("[data-campaign-verdict]")
    assert page.inner_text("[data-campaign-verdict]") == summary["verdict"]["text"]
    assert float(page.inner_text("[data-campaign-gamma]")) == pytest.approx(summary["gamma"],
                                                                            rel=5e-6)
    page.screenshot(path=str(tmp_path / "campaign.png"), full_page=True)
    assert (tmp_path / "campaign.png").stat().st_size > 10_000


@pytest.mark.slow
def test_the_page_opens_on_the_answer(generated, browser_page):
    """Without a click, the visible text shows every design's gamma and guarantee kind: the
    Summary tab is the first thing a reader sees (the text as rendered, not the page source)."""
    page = browser_page
    errors, _ = _open(page, generated / REPORT_NAME)
    assert errors == []
    visible = page.eval_on_selector_all(
        "section.tab", "els => els.filter(e => !e.hidden && e.offsetHeight > 0).map(e => e.id)")
    assert visible == ["summary"]
    text = page.inner_text("section#summary")
    controllers = [json.loads(p.read_text()) for p in sorted(generated.glob("*_controller.json"))]
    assert controllers
    for data in controllers:
        row = page.inner_text(f"tr[data-summary-design='{data['design']}']")
        assert f"{data['gamma']:.6g}" in row, (data["design"], row)
        assert data["guarantee_record"]["kind"] in row, (data["design"], row)
        verified = "pass" if data["verification"]["passed"] else "FAIL"
        assert page.inner_text(f"[data-summary-verified='{data['design']}']") == verified
    claim = json.loads((generated / "experiment" / "summary.json").read_text()).get("claim")
    if claim:
        assert claim["statement"] in text
