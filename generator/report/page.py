"""`report.html`: one self-contained page per `generate` or `campaign` output folder.

`write_report(folder)` reads what is on disk (sources.py), computes the frozen-rho responses of
every design (frozen.py), draws them (figures.py; also written as PNG under `<folder>/design/`)
and renders `templates/report/page.html.j2`: figures inline as PNG data URIs, CSS inline, a few
lines of script for the tabs (without script every section shows), nothing fetched. The
template receives text and numbers already formatted here; it computes nothing.
"""

from __future__ import annotations

import base64
import functools
import math
from dataclasses import dataclass
from pathlib import Path

from .. import __version__
from ..designs import class_of_json
from ..errors import ReportError
from ..files import atomic_output
from ..lpv.embedding import automatic_scheduling
from ..model.expressions import expression_to_text
from ..model.plant import Plant
from .figures import bode_figure, poles_figure, sensitivity_figure
from .frozen import analyse, conditioning
from .sources import ControllerRecord, ReportSources, read_sources

REPORT_NAME = "report.html"
DESIGN_FOLDER = "design"
#: rows of campaign.csv shown on the page (the largest ratios first)
CAMPAIGN_ROWS = 20
_MARK = {"pass": "pass", "fail": "FAIL", "info": "info"}
_YES = {True: "yes", False: "NO", None: "n/a"}


@dataclass(frozen=True)
class WrittenReport:
    page: Path
    figures: tuple[Path, ...]

    def files(self) -> list[Path]:
        return [self.page, *self.figures]


def num(v, spec: str = ".4g") -> str:
    """A number for the page; 'n/a' for a missing or non-finite one."""
    if v is None or isinstance(v, bool):
        return "n/a" if v is None else _YES[v]
    try:
        f = float(v)
    except (TypeError, ValueError):
        return str(v)
    return format(f, spec) if math.isfinite(f) else "n/a"


def _data_uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def _figure(png: bytes, alt: str, file: str | None = None) -> dict:
    return {"src": _data_uri(png), "alt": alt, "file": file}


def _file_figure(path: Path, alt: str, rel: str) -> dict | None:
    return _figure(path.read_bytes(), alt, rel) if path.is_file() else None


# ---- the model -------------------------------------------------------------------------------

def _tf_text(tf) -> str:
    def poly(c):
        n = len(c) - 1
        terms = [f"{v:g}" + ("" if n - k == 0 else " s" if n - k == 1 else f" s^{n - k}")
                 for k, v in enumerate(c) if v != 0]
        return " + ".join(terms) or "0"
    return poly(tf.num) if tf.is_static else f"({poly(tf.num)}) / ({poly(tf.den)})"


def _source_text(source: str) -> str:
    return source if source.startswith("<") else Path(source).name


def _limits_text(limits) -> str:
    """An input's actuator limits as the page shows them ('none' for an unlimited input)."""
    if limits is None:
        return "none"
    parts = []
    if math.isfinite(limits.min) or math.isfinite(limits.max):
        parts.append(f"{num(limits.min, 'g')} <= u <= {num(limits.max, 'g')}"
                     .replace("n/a <= ", "").replace(" <= n/a", ""))
    if limits.rate_max is not None:
        parts.append(f"|du/dt| <= {limits.rate_max:g}")
    parts.append(f"anti-windup {limits.anti_windup}")
    return ", ".join(parts)


def model_context(name: str, plant: Plant | str) -> dict:
    if isinstance(plant, str):
        return {"name": name, "missing": plant}
    var = lambda v: {"name": v.name, "unit": v.unit or "-", "description": v.description}  # noqa: E731
    return {
        "name": plant.name, "missing": None, "description": plant.description,
        "source": _source_text(plant.source),
        "parameters": [{"name": k, "value": f"{v:g}"} for k, v in plant.parameters.items()],
        "states": [var(v) | {"equation": f"d{v.name}/dt = {expression_to_text(f)}"}
                   for v, f in zip(plant.states, plant.derivatives)],
        "inputs": [var(v) | {"limits": _limits_text(getattr(v, "limits", None))} for v in plant.inputs],
        "disturbances": [var(v) | {"adds_to": v.adds_to} for v in plant.disturbances],
        "outputs": [var(o) | {"equation": f"{o.name} = {expression_to_text(o.expression)}"}
                    for o in plant.outputs],
        "weights": [{"name": f"{w}[{i}]", "tf": _tf_text(tf)}
                    for w in ("W1", "W2", "W3") for i, tf in enumerate(getattr(plant.wiring, w))],
        "wiring": plant.wiring.kind,
        "scheduling": [{"design": d + (" (auto)" if spec.auto else ""), "name": s.name,
                        "map": expression_to_text(s.map), "lower": f"{s.lower:g}", "upper": f"{s.upper:g}"}
                       for d, spec in plant.designs.items()
                       for s in (automatic_scheduling(plant, d).variables if spec.auto else spec.scheduling)],
    }


# ---- a design --------------------------------------------------------------------------------

def _rows(d: dict, prefix: str = "") -> list[dict]:
    """A nested JSON object flattened to (field, value) rows for a table."""
    rows = []
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            rows += _rows(v, key + ".")
        elif isinstance(v, list) and len(v) > 8:
            rows.append({"field": key, "value": f"[{len(v)} values]"})
        else:
            text = (num(v) if isinstance(v, bool) or v is None else str(v) if isinstance(v, int)
                    else num(v, ".6g") if isinstance(v, float) else str(v))
            rows.append({"field": key, "value": text})
    return rows


def _guarantee(value) -> dict:
    """A guarantee given as text only (a campaign's summary)."""
    return {"text": str(value or ""), "rows": []}


def _guarantee_record(data: dict) -> tuple[dict, dict | None]:
    """The controller's guarantee (its structured record: the claim, the rates of rho, where)
    and the sampled-data figure with the step-size advice, when the JSON holds one."""
    from ..interop.controller_json import guarantee_from_json

    g = guarantee_from_json(data)
    rows = [{"field": "kind", "value": g.kind}, {"field": "claim", "value": g.claim()},
            {"field": "signals", "value": g.signal_class},
            {"field": "rates of rho", "value": g.rate_text()},
            {"field": "region", "value": g.region}, {"field": "time domain", "value": g.time_domain}]
    if g.lmi_points:
        rows.append({"field": "LMIs imposed", "value": g.lmi_points})
    guarantee = {"text": g.text(with_sampled=False), "rows": rows, "kind": g.kind,
                 "rate": g.rate_text(), "time_domain": g.time_domain}
    sd = g.sampled
    if sd is None:
        return guarantee, None
    gamma = float(data["gamma"])
    return guarantee, {
        "text": sd.text(), "advice": sd.advice_text(),
        "rows": [{"h": f"{h:g}", "norm": f"{n:.4g}", "over_gamma": f"{n / gamma:.3f}",
                  "advised": h == sd.advised_step} for h, n in sd.advice]}


def _units(plant) -> tuple[str, str]:
    if isinstance(plant, Plant):
        units = lambda vs: vs[0].unit if len({v.unit for v in vs}) == 1 else ""  # noqa: E731
        return units(plant.outputs), units(plant.inputs)
    return "", ""


def design_context(rec: ControllerRecord, plant) -> tuple[dict, list[tuple[str, bytes]]]:
    data = rec.data
    ver = data.get("verification") or {}
    checks = [{"state": _MARK.get(c["state"], c["state"]), "name": c["check"],
               "measured": c["measured"]} for c in ver.get("checks", [])]
    cond = conditioning(data)
    y_unit, u_unit = _units(plant)
    stem = f"{rec.model}_{rec.design}"
    what = f"{rec.model}, design {rec.design} (gamma = {rec.gamma:.4g})"
    # a --sampled controller exists at its step h only: no continuous frozen-rho figures
    a = analyse(data) if class_of_json(data).continuous else None
    pngs = [] if a is None else [(f"{stem}_sensitivities.png", sensitivity_figure(
                a, f"{what}: closed-loop channels at frozen rho", y_unit=y_unit, u_unit=u_unit)),
            (f"{stem}_controller_bode.png", bode_figure(
                a, f"{what}: frozen controller dK(rho)", y_unit=y_unit, u_unit=u_unit)),
            (f"{stem}_poles.png", poles_figure(
                a, f"{what}: poles of the frozen loops over P"))]
    alts = ("singular values of S, KS and T with the inverse weights at frozen rho",
            "Bode plot of the frozen controller", "poles of the frozen closed loops over P")
    guarantee, sampled = _guarantee_record(data)
    ctx = {
        "id": f"design-{rec.model}-{rec.design}", "model": rec.model, "name": rec.design,
        "file": rec.path.name, "preset": data.get("preset"),
        "gamma": f"{rec.gamma:.6g}", "gamma_full": repr(rec.gamma),
        "realization": (data.get("realization") or {}).get("form"),
        "guarantee": guarantee,
        "options": _rows(data.get("options") or {}),
        "solver": [r for r in _rows(data.get("solver") or {}) if r["field"] != "lmi_points"],
        "verification": {"points": ver.get("points"), "passed": ver.get("passed"),
                         "checks": checks},
        "sampled_data": sampled,
        "divides": "I - YX" in cond and class_of_json(data).divides_by_i_minus_yx,
        "conditioning": [{"matrix": k, "cond": f"{v['cond']:.3g}",
                          "rho": ", ".join(f"{r:.3g}" for r in v["rho"] or [])}
                         for k, v in cond.items()],
        "fastest_pole": num(ver.get("fastest_pole"), ".4g"),
        "fastest_pole_rho": ", ".join(f"{r:.3g}" for r in ver.get("fastest_pole_rho") or []),
        "frozen_points": "" if a is None else ", ".join(
            "(" + ", ".join(f"{r:.3g}" for r in p.rho) + ")" for p in a.points),
        "figures": [_figure(png, alt, f"{DESIGN_FOLDER}/{name}")
                    for (name, png), alt in zip(pngs, alts)],
    }
    return ctx, pngs


# ---- the experiment --------------------------------------------------------------------------

def _case_of(run: dict) -> str:
    if run.get("case"):
        return str(run["case"])
    return f"d{run['disturbance_N']:g}" if run.get("disturbance_N") is not None else "run"


def experiment_context(sources: ReportSources, y_unit: str = "", u_unit: str = "") -> dict | None:
    from ..experiment.runner import checks_state, deviations

    exp = sources.experiment
    if exp is None:
        return None
    s = exp.summary
    figures, used = [], set()
    names = [Path(f).name for f in s.get("figures", [])]
    cases: dict[str, dict] = {}
    yu, uu = (f" [{y_unit}]" if y_unit else ""), (f" [{u_unit}]" if u_unit else "")
    for r in s.get("runs", []):
        case = _case_of(r)
        c = cases.setdefault(case, {"name": case, "runs": [], "figures": [], "verdict_names": [],
                                    "metric_names": []})
        run = {"name": f"{r.get('design')}_{case}", "design": r.get("design"),
               "complete": bool(r.get("complete")), "error": r.get("error"),
               "checks_state": "FAIL", "checks": [], "checks_note": None, "verdicts": {},
               "metrics": {}}
        if r.get("complete"):
            m = r.get("metrics", {})
            db, da = deviations(r)
            run |= {"checks_state": checks_state(r),
                    "checks": [{"name": k, "state": "pass" if v else "FAIL"}
                               for k, v in (r.get("checks") or {}).items()],
                    "checks_note": "; ".join(n for n in (
                        r.get("checks_note"), r.get("checks_window_note"),
                        *(f"{what} {r[key]}" for key, what in (
                            ("sampled_data_reference_note", "sampled-data reference"),
                            ("continuous_reference_note", "continuous reference")) if r.get(key)),
                        (r.get("transient") or {}).get("text") if (r.get("transient") or {}).get("text")
                        not in (None, "tracks") else None) if n) or None,
                    "verdicts": {k: _YES.get(v, str(v)) for k, v in (r.get("verdicts") or {}).items()},
                    "metrics": dict([
                        ("overshoot [%]", num(m.get("overshoot_percent"), ".1f")),
                        ("undershoot (wrong way) [%]", num(m.get("undershoot_percent"), ".1f")),
                        (f"peak |e| after the reference change{yu}",
                         num(m.get("peak_abs_e_after_change"), ".3g")),
                        ("settling time [s]", num(m.get("settling_time"), ".2f")),
                        (f"max |e| over the last window{yu}", num(m.get("max_abs_e_last"), ".3g")),
                        (f"peak-to-peak e over the last window{yu}",
                         num(m.get("peak_to_peak_e_last"), ".3g")),
                        ("rho range", f"[{num(m.get('min_rho'), '.3g')}, {num(m.get('max_rho'), '.3g')}]"),
                        ("time rho outside P [s]", num(m.get("time_rho_outside"), ".3g")),
                        (f"u range{uu}", f"[{num(m.get('u_min'), '.3g')}, {num(m.get('u_max'), '.3g')}]"),
                        (f"max |dy| vs the sampled-data reference{yu}", num(db, ".2g")),
                        (f"max |dy| vs the continuous reference{yu}", num(da, ".2g"))]
                        # a model with actuator limits: the guarantee's bound does not hold then
                        + ([("time saturated [s]", num(m.get("time_saturated"), ".3g"))]
                           if "time_saturated" in m else []))}
        for k in run["verdicts"]:
            if k not in c["verdict_names"]:
                c["verdict_names"].append(k)
        for k in run["metrics"]:
            if k not in c["metric_names"]:
                c["metric_names"].append(k)
        c["runs"].append(run)
    for case, c in cases.items():
        for n in names:
            if Path(n).stem.endswith(f"_{case}"):
                path = exp.folder / n
                f = _file_figure(path, f"experiment, case {case}", f"experiment/{n}")
                if f:
                    c["figures"].append(f)
                    used.add(n)
    for n in names:
        if n not in used:
            f = _file_figure(exp.folder / n, f"experiment figure {n}", f"experiment/{n}")
            if f:
                figures.append(f)
    claim = s.get("claim")
    head = (f"{s.get('kind', 'model')} experiment: {num(s.get('stop_time'), 'g')} s, "
            f"h = {num(s.get('step_size'), 'g')} s, {s.get('mode')}")
    if s.get("reference_signal"):
        head += f", reference {s['reference_signal']}"
    return {"head": head, "passed": s.get("passed"), "errors": s.get("errors", []),
            "note": (s.get("experiment") or {}).get("note"),
            "figures": figures, "cases": list(cases.values()),
            "claim": None if not claim else {
                "reproduced": claim.get("reproduced"), "statement": claim.get("statement"),
                "evidence": claim.get("evidence", []),
                "verdicts": [{"name": k, "value": _YES.get(v, str(v))}
                             for k, v in (claim.get("verdicts") or {}).items()]}}


# ---- the summary: the answer first ------------------------------------------------------------

#: the metrics of a run the summary shows (the rest are on the experiment tab)
SUMMARY_METRICS = ("overshoot [%]", "settling time [s]", "time saturated [s]")


def summary_context(designs: list[dict], experiment: dict | None, campaign: dict | None) -> dict:
    """Per design: gamma, the guarantee (kind, rate scope, time domain, sampled-data norm and
    step advice), the verification verdict and the experiment's verdicts with key metrics; then
    the paper's claim and the campaign's verdict. Built from the contexts of the other tabs, so
    the summary cannot disagree with them."""
    runs = [r for c in (experiment or {}).get("cases", []) for r in c["runs"]]
    rows = []
    for d in designs:
        mine = [r for r in runs if r["design"] == d["name"]]
        sd = d["sampled_data"]
        rows.append({
            "id": d["id"], "name": d["name"], "model": d["model"], "gamma": d["gamma"],
            "kind": d["guarantee"].get("kind", ""), "rate": d["guarantee"].get("rate", ""),
            "time_domain": d["guarantee"].get("time_domain", ""),
            "sampled": sd["text"] if sd else "", "advice": sd["advice"] if sd else "",
            "verified": {True: "pass", False: "FAIL"}.get(d["verification"]["passed"], "n/a"),
            "points": d["verification"]["points"],
            "runs": [{"name": r["name"], "checks": r["checks_state"],
                      "verdicts": [{"name": k, "value": v} for k, v in r["verdicts"].items()],
                      "metrics": [{"name": k, "value": r["metrics"][k]}
                                  for k in r["metrics"] if k in SUMMARY_METRICS
                                  or k.startswith("max |e| over the last window")]}
                     for r in mine]})
    claim = (experiment or {}).get("claim")
    return {"designs": rows, "claim": claim,
            "experiment_passed": None if experiment is None else experiment["passed"],
            "campaign": None if campaign is None else {
                "design": campaign["design"], "verdict": campaign["verdict"],
                "passed": campaign["passed"]}}


# ---- a campaign ------------------------------------------------------------------------------

CAMPAIGN_COLUMNS = ("kind", "pair", "member", "mode", "ratio", "rho_in_P", "guarantee_applies",
                    "max_rho", "max_rho_rate", "norm_z", "norm_w", "complete")


def campaign_context(sources: ReportSources) -> dict | None:
    c = sources.campaign
    if c is None:
        return None
    s = c.summary
    gamma = s.get("gamma")
    kinds = [{"kind": k, "count": v.get("count"), "inside": v.get("count_rho_in_P"),
              "applies": v.get("count_guarantee_applies"),
              "max_in": num(v.get("max_ratio_rho_in_P")),
              "over_gamma": num(v.get("max_ratio_rho_in_P_over_gamma"), ".3f"),
              "max_all": num(v.get("max_ratio_all")),
              "above": v.get("count_rho_in_P_above_gamma")}
             for k, v in (s.get("kinds") or {}).items()]

    def ratio(row):
        try:
            return float(row.get("ratio") or "nan")
        except ValueError:
            return math.nan
    ranked = sorted((r for r in c.rows if not math.isnan(ratio(r))), key=ratio, reverse=True)
    figures = [f for f in (_file_figure(c.folder / n, alt, n) for n, alt in (
        ("ratio_distribution.png", "distribution of the measured gains against gamma"),
        ("worst_case.png", "the worst case's signals"))) if f]
    verdict = s.get("verdict") or {}
    return {"head": (f"campaign of {s.get('model')} {s.get('design')} (preset {s.get('preset')}): "
                     f"gamma = {num(gamma)}, {s.get('pairs')} pairs, T = {num(s.get('horizon'), 'g')}"
                     f" s, h = {num(s.get('step_size'), 'g')} s, seed {s.get('seed')}"),
            "gamma": num(gamma, ".6g"), "design": s.get("design"),
            "verdict": verdict.get("text"), "passed": _YES.get(verdict.get("passed"), "n/a"),
            "not_guaranteed": list((verdict.get("not_guaranteed") or {}).values()),
            "sampled": _rows(s["sampled_data_norm"]) if s.get("sampled_data_norm") else [],
            "guarantee": _guarantee(s.get("guarantee")), "kinds": kinds,
            "search": _rows(s["search"]) if s.get("search") else [],
            "worst": _rows(s["worst_case"]) if s.get("worst_case") else [],
            "montecarlo": _rows(s["montecarlo"].get("fractions") or {}) if s.get("montecarlo") else [],
            "figures": figures, "columns": CAMPAIGN_COLUMNS,
            "rows": [[r.get(k, "") for k in CAMPAIGN_COLUMNS] for r in ranked[:CAMPAIGN_ROWS]],
            "rows_total": len(c.rows), "rows_shown": min(len(ranked), CAMPAIGN_ROWS)}


# ---- the page --------------------------------------------------------------------------------

@functools.lru_cache(maxsize=None)
def _template():
    import jinja2

    from ..fmu.codegen import template_path

    # templates/ is found as the FMU templates are: the installed generator.templates, or the
    # source tree's templates/ when `generator` is imported from a checkout (the tests)
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(template_path("report"))),
                             autoescape=True, undefined=jinja2.StrictUndefined,
                             trim_blocks=True, lstrip_blocks=True)
    return env.get_template("page.html.j2")


def render_page(sources: ReportSources) -> tuple[str, list[tuple[str, bytes]]]:
    """The page's HTML and the design figures (file name, PNG bytes)."""
    models = [model_context(name, plant) for name, plant in sources.models.items()]
    designs, pngs = [], []
    for rec in sources.controllers:
        ctx, figs = design_context(rec, sources.models.get(rec.model))
        designs.append(ctx)
        pngs += figs
    first = next(iter(sources.models.values()), None)
    experiment = experiment_context(sources, *_units(first))
    campaign = campaign_context(sources)
    summary = summary_context(designs, experiment, campaign)
    tabs = [{"id": "summary", "label": "Summary"}]
    tabs += ([{"id": "model", "label": "Model"}] if models else [])
    tabs += [{"id": d["id"], "label": f"Design {d['name']}" + (f" ({d['model']})" if len(models) > 1
                                                                else "")} for d in designs]
    if experiment:
        tabs.append({"id": "experiment", "label": "Experiment"})
    if campaign:
        tabs.append({"id": "campaign", "label": "Campaign"})
    title = (f"lpvfmu report: {', '.join(sources.models) or (campaign or {}).get('design', '')}"
             f" ({sources.kind})")
    html = _template().render(title=title, generator=f"lpvfmu {__version__}",
                              folder=sources.folder.name, kind=sources.kind, tabs=tabs,
                              summary=summary, models=models, designs=designs, experiment=experiment,
                              campaign=campaign)
    return html, pngs


def write_report(folder: str | Path) -> WrittenReport:
    """Build `<folder>/report.html` (and the frozen-rho PNGs under `<folder>/design/`) from the
    output of `lpvfmu generate` or `lpvfmu campaign` in `folder`.

    Parameters
    ----------
    folder : path
        A `generate --out` or `campaign --out` folder.

    Returns
    -------
    WrittenReport
        The page and the figure files. Raises ReportError (an LpvFmuError) for a folder that
        holds neither output; nothing is written then.

    Examples
    --------
    >>> write_report("fmus").page                                  # doctest: +SKIP
    PosixPath('fmus/report.html')
    """
    sources = read_sources(folder)           # every input checked (report/validate.py)
    try:
        html, pngs = render_page(sources)
    except (ArithmeticError, LookupError, TypeError, ValueError) as exc:
        # a combination of values the checks do not cover (shapes that do not fit): still
        # one line, nothing written, the old page kept
        raise ReportError(f"{sources.folder}: the files' content does not make a page "
                          f"({type(exc).__name__}: {exc}); regenerate the folder") from None
    written = []
    for name, png in pngs:
        path = sources.folder / DESIGN_FOLDER / name
        with atomic_output(path, suffix=".png") as tmp:
            tmp.write_bytes(png)
        written.append(path)
    page = sources.folder / REPORT_NAME
    with atomic_output(page, suffix=".html") as tmp:
        tmp.write_text(html, encoding="utf-8")
    return WrittenReport(page=page, figures=tuple(written))
