"""The report page (generator/report/): the frozen-rho responses are the synthesized loop's, the
page shows what the files hold, is self-contained, and bad folders are one clear error."""

from __future__ import annotations

import json
import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from generator.cli import main
from generator.experiment.runner import checks_state
from generator.report.frozen import analyse, loop_states
from generator.report.page import REPORT_NAME
from generator.synthesis.hinf import closed_loop

MAX_BYTES = 3 * 1024 * 1024


def _controllers(folder: Path) -> dict[str, dict]:
    return {json.loads(p.read_text())["design"]: json.loads(p.read_text())
            for p in sorted(folder.glob("*_controller.json"))}


class _Page(HTMLParser):
    """Every <img> src, every element with a data-* attribute and its text."""

    def __init__(self):
        super().__init__()
        self.images, self.marked, self.links, self._open = [], [], [], []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.images.append(a.get("src", ""))
        for k in ("href", "src"):
            if k in a and tag != "img":
                self.links.append(a[k])
        if tag in ("link", "iframe", "object", "embed") or (tag == "script" and "src" in a):
            self.links.append(a.get("src") or a.get("href") or a.get("data") or tag)
        data = {k: v for k, v in a.items() if k.startswith("data-")}
        if data and tag in ("span", "td", "p"):
            self._open.append([tag, data, ""])

    def handle_data(self, text):
        for entry in self._open:
            entry[2] += text

    def handle_endtag(self, tag):
        if self._open and self._open[-1][0] == tag:
            self.marked.append(self._open.pop())


def _parse(path: Path) -> _Page:
    page = _Page()
    page.feed(path.read_text(encoding="utf-8"))
    return page


def _value(page: _Page, attr: str, value: str | None = None) -> list[str]:
    return [text.strip() for _, data, text in page.marked
            if attr in data and (value is None or data[attr] == value)]


# ---- the mathematics ---------------------------------------------------------------------------

def _frequency_response(A, B, C, D, omega) -> np.ndarray:
    s = 1j * omega[:, None, None]
    return C @ np.linalg.solve(s * np.eye(len(A)) - A, B) + D if len(A) else np.broadcast_to(
        D, (len(omega),) + D.shape)


@pytest.mark.slow
@pytest.mark.parametrize("design", ["l2", "li2"])
def test_frozen_channels_are_the_plant_with_the_controller(generated, design):
    """S, K S and T on the page (from the weighted closed loop w -> z divided by the weights)
    equal 1/(1 + G K), K/(1 + G K), G K/(1 + G K) of the plant G = u -> y and the frozen dK, both
    evaluated here with numpy; |W1 S| and |W2 K S| stay below gamma (the synthesis' bound)."""
    data = _controllers(generated)[design]
    a = analyse(data)
    by_rho = {tuple(x["rho"]): x for x in data["samples"]}
    states = loop_states(data["samples"])
    assert len(a.points) == 5
    for p in a.points:
        x = by_rho[p.rho]
        P = {k: np.atleast_2d(np.array(v)) for k, v in x["plant"].items()}
        K = [np.atleast_2d(np.array(x["controller"][k])) for k in ("Ak", "Bk", "Ck", "Dk")]
        ix = np.ix_(states, states)
        # e = r - y = C2 x + D21 w: y = -C2 x (D22 = 0)
        G = _frequency_response(P["A"][ix], P["B2"][states], -P["C2"][:, states], -P["D22"],
                                a.omega)[:, 0, 0]
        Kw = _frequency_response(*K, a.omega)[:, 0, 0]
        L = G * Kw
        # rtol 1e-5: at 1e-5 rad/s the closed loop is solved with sI - A near its slow poles
        np.testing.assert_allclose(p.sv_S[0], np.abs(1 / (1 + L)), rtol=1e-5)
        np.testing.assert_allclose(p.sv_KS[0], np.abs(Kw / (1 + L)), rtol=1e-5)
        T = np.abs(L / (1 + L))
        shown = T > 1e-8              # below: T = 1 - S is round-off (the plot shows 160 dB)
        np.testing.assert_allclose(p.sv_T[0][shown], T[shown], rtol=1e-5)
        assert np.max(a.W1_mag[0] * p.sv_S[0]) <= a.gamma * (1 + 1e-3)
        assert np.max(a.W2_mag[0] * p.sv_KS[0]) <= a.gamma * (1 + 1e-3)


@pytest.mark.slow
def test_every_design_stays_below_its_bounds(generated):
    """For every design in the folder (li2x reads [r; y], not e): |W1 S|, |W2 K S| <= gamma."""
    for design, data in _controllers(generated).items():
        a = analyse(data)
        for p in a.points:
            assert np.max(a.W1_mag[0] * p.sv_S[0]) <= a.gamma * (1 + 1e-3), design
            assert np.max(a.W2_mag[0] * p.sv_KS[0]) <= a.gamma * (1 + 1e-3), design


@pytest.mark.slow
def test_loop_states_and_poles(generated, duffing):
    """The loop's states are the plant's (the weights' are not both reached from u and seen at
    y); its poles are eigenvalues of the frozen generalized closed loop."""
    from generator.lpv.embedding import resolve_design
    from generator.lpv.genplant import generalized_plant

    data = _controllers(generated)["li2"]
    gp = generalized_plant(duffing, *resolve_design(duffing, "li2"))
    states = loop_states(data["samples"])
    assert [gp.state_names[i] for i in states] == [s.name for s in duffing.states]
    a = analyse(data)
    for x, poles in zip(data["samples"], a.poles):
        P = {k: np.atleast_2d(np.array(v)) for k, v in x["plant"].items()}
        K = [np.atleast_2d(np.array(x["controller"][k])) for k in ("Ak", "Bk", "Ck", "Dk")]
        eig = np.linalg.eigvals(closed_loop(P, *K)[0])
        assert len(poles) == len(states) + len(K[0])
        for p in poles:
            assert np.min(np.abs(eig - p)) <= 1e-6 * max(1.0, abs(p))
        assert np.all(poles.real < 0)


# ---- the page --------------------------------------------------------------------------------

@pytest.mark.slow
def test_generate_writes_a_self_contained_page(generated):
    page_path = generated / REPORT_NAME
    assert page_path.stat().st_size <= MAX_BYTES
    page = _parse(page_path)
    html = page_path.read_text(encoding="utf-8")
    # every figure inline, nothing fetched
    assert len(page.images) >= 6 + 3
    assert all(src.startswith("data:image/png;base64,") for src in page.images)
    assert page.links == []
    assert not re.search(r"https?://", html)
    assert str(generated) not in html          # no absolute path of this machine
    # the frozen-rho figures are files too, real PNGs
    pngs = sorted((generated / "design").glob("*.png"))
    assert len(pngs) == 3 * len(_controllers(generated))
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)


@pytest.mark.slow
def test_page_shows_what_the_files_hold(generated):
    page = _parse(generated / REPORT_NAME)
    for design, data in _controllers(generated).items():
        (shown,) = _value(page, "data-gamma", design)
        assert float(shown) == pytest.approx(data["gamma"], rel=5e-6)
    summary = json.loads((generated / "experiment" / "summary.json").read_text())
    for run in summary["runs"]:
        name = f"{run['design']}_{run.get('case') or 'd%g' % run['disturbance_N']}"
        (shown,) = _value(page, "data-checks-state", name)
        assert shown == (checks_state(run) if run.get("complete") else "FAIL")
    verdicts = (summary.get("claim") or {}).get("verdicts", {})
    assert verdicts
    for name, value in verdicts.items():
        assert _value(page, "data-verdict", name) == [{True: "yes", False: "NO"}[value]]
    states = [t for t in _value(page, "data-check-state")]
    expected = [c["state"].replace("fail", "FAIL") for d in _controllers(generated).values()
                for c in d["verification"]["checks"]]
    assert states == expected


@pytest.mark.slow
def test_report_command_rebuilds_the_page(generated, tmp_path, capsys):
    """`lpvfmu report DIR` on a copy of the folder gives the same page."""
    import shutil
    copy = tmp_path / "copy"
    shutil.copytree(generated, copy)
    (copy / REPORT_NAME).unlink()
    shutil.rmtree(copy / "design")
    assert main(["report", str(copy)]) == 0
    assert "report.html" in capsys.readouterr().out
    # the same page, but for the folder's name in its header
    named = f"<code>{generated.name}</code>"
    assert (copy / REPORT_NAME).read_text() == \
        (generated / REPORT_NAME).read_text().replace(named, "<code>copy</code>", 1)


def test_model_shown_from_the_json_when_its_file_is_elsewhere(generated, tmp_path):
    """The controller JSON names its model file by name only: from any other folder the report
    showed 'not there' for every model file of a user's own; it shows the model the JSON holds."""
    from generator.model import builtin_model
    from generator.report.sources import read_sources

    for path in generated.glob("*_controller.json"):
        data = json.loads(path.read_text())
        data["source"] = "my_duffing.toml"                  # not in the working folder
        (tmp_path / path.name).write_text(json.dumps(data))
    model = read_sources(tmp_path).models["duffing"]
    assert not isinstance(model, str), model
    assert model.to_dict() == {k: v for k, v in builtin_model().to_dict().items() if k != "experiment"}
    assert model.source == "my_duffing.toml"


@pytest.mark.slow
def test_campaign_writes_its_page(campaigned):
    page = _parse(campaigned / REPORT_NAME)
    summary = json.loads((campaigned / "summary.json").read_text())
    (gamma,) = _value(page, "data-campaign-gamma")
    assert float(gamma) == pytest.approx(summary["gamma"], rel=5e-6)
    (verdict,) = _value(page, "data-campaign-verdict")
    assert verdict == summary["verdict"]["text"]
    (passed,) = _value(page, "data-campaign-passed")
    assert passed == {True: "yes", False: "NO", None: "n/a"}[summary["verdict"]["passed"]]
    assert all(src.startswith("data:image/png;base64,") for src in page.images)
    assert len(page.images) >= 2 + 3          # histograms, worst case, the design's figures


# ---- bad input -------------------------------------------------------------------------------

def _user_error(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lpvfmu: error: ")
    assert "Traceback" not in err[0]
    return err[0]


def test_report_on_a_folder_without_outputs(tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("nothing of ours")
    line = _user_error(capsys, ["report", str(tmp_path)])
    assert str(tmp_path) in line and "generate" in line and "campaign" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]
    line = _user_error(capsys, ["report", str(tmp_path / "missing")])
    assert "not a folder" in line


def test_report_on_a_damaged_controller_json(tmp_path, capsys):
    (tmp_path / "duffing_li2_controller.json").write_text('{"format": 1,\n "design": ')
    line = _user_error(capsys, ["report", str(tmp_path)])
    assert "duffing_li2_controller.json:2: invalid JSON" in line
    assert not (tmp_path / REPORT_NAME).exists() and not (tmp_path / "design").exists()


@pytest.mark.slow
@pytest.mark.parametrize("design", ["l2", "li2", "li2x"])
def test_frequency_responses_are_python_controls(generated, design):
    """report.frozen.frequency_response (one batched numpy solve, for speed) equals
    python-control's frequency_response of the same state-space loop: the frozen weighted
    closed loop and the controller, at every shown rho, on the page's frequency grid."""
    import control

    from generator.report.frozen import frequency_grid, frequency_response

    data = _controllers(generated)[design]
    omega = frequency_grid(data["samples"])
    for x in data["samples"][::10]:
        P = {k: np.atleast_2d(np.array(v, dtype=float)) for k, v in x["plant"].items()}
        K = [np.atleast_2d(np.array(x["controller"][k], dtype=float)) for k in ("Ak", "Bk", "Ck", "Dk")]
        for mats in (closed_loop(P, *K), K):
            ours = np.moveaxis(frequency_response(*mats, omega), 0, -1)     # (out, in, n_omega)
            theirs = control.frequency_response(control.ss(*mats), omega, squeeze=False).complex
            assert theirs.shape == ours.shape
            np.testing.assert_allclose(ours, theirs, rtol=1e-9, atol=1e-12 * np.abs(theirs).max())


# ---- the summary and the model from the controller JSON ----------------------------------------

@pytest.mark.slow
def test_summary_gives_every_design_its_gamma_guarantee_and_verdict(generated):
    page = _parse(generated / REPORT_NAME)
    html = (generated / REPORT_NAME).read_text(encoding="utf-8")
    # the summary is the first section (and the first tab)
    assert html.index('id="summary"') < html.index('data-section="model"')
    for design, data in _controllers(generated).items():
        (gamma,) = _value(page, "data-summary-gamma", design)
        assert float(gamma) == pytest.approx(data["gamma"], rel=5e-6)
        assert _value(page, "data-summary-kind", design) == [data["guarantee_record"]["kind"]]
        assert _value(page, "data-summary-verified", design) == [
            "pass" if data["verification"]["passed"] else "FAIL"]


LIMITED_INPUT = '[inputs.u]\nunit = "N"\nmax = 8.0\nanti_windup = "back_calculation"\n'


@pytest.mark.slow
def test_model_tab_comes_from_the_controller_json(tmp_path, monkeypatch, capsys):
    """A report rebuilt by `lpvfmu report DIR` from another working directory, with the model
    file gone, still shows the model with its actuator limits (from the controller JSON)."""
    text = (Path(__file__).resolve().parents[2] / "examples" / "duffing.toml").read_text()
    assert '[inputs.u]\nunit = "N"\n' in text
    made = tmp_path / "made"
    made.mkdir()
    (made / "limited.toml").write_text(text.replace('[inputs.u]\nunit = "N"\n', LIMITED_INPUT, 1))
    monkeypatch.chdir(made)
    assert main(["generate", "limited.toml", "--design", "li2", "--no-check", "--out", "out"]) == 0
    (made / "limited.toml").unlink()                # the model file is not read again
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    (made / "out" / REPORT_NAME).unlink()
    capsys.readouterr()
    assert main(["report", str(made / "out")]) == 0
    page = _parse(made / "out" / REPORT_NAME)
    (limits,) = _value(page, "data-limits", "u")
    assert "u <= 8" in limits and "back_calculation" in limits, limits
    html = (made / "out" / REPORT_NAME).read_text(encoding="utf-8")
    assert "is not there" not in html
    assert "dx2/dt" in html                           # the equations are on the page
