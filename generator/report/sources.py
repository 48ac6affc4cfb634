"""What a report is built from: the files `lpvfmu generate` or `lpvfmu campaign` left in a folder.

A generate folder holds `<model>_<design>_controller.json` (format 1, one per design) and, unless
--no-check, `experiment/summary.json` with `experiment/<run>/report.json`; a campaign folder holds
`summary.json` (with its `verdict` and `kinds`), `campaign.csv` and the figures, and names the
controller JSON it measured. Everything is read here, once; the page is built from these objects.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

from ..designs import DESIGN_NAMES, DESIGNS
from ..errors import LpvFmuError, ReportError
from ..model.plant import Plant
from .validate import (
    check_campaign,
    check_controller,
    check_experiment,
    check_regular_file,
    read_campaign_csv,
)

CONTROLLER_GLOB = "*_controller.json"
CONTROLLER_FORMAT = 1


@dataclass(frozen=True)
class ControllerRecord:
    """One controller JSON as written by `generate` / `synthesize` (its parsed content)."""

    path: Path
    data: dict

    @property
    def design(self) -> str:
        return self.data["design"]

    @property
    def model(self) -> str:
        return self.data["model"]

    @property
    def gamma(self) -> float:
        return float(self.data["gamma"])


@dataclass(frozen=True)
class ExperimentRecord:
    """experiment/summary.json and the folder it is in."""

    folder: Path
    summary: dict


@dataclass(frozen=True)
class CampaignRecord:
    """A campaign's summary.json and campaign.csv rows (as text cells)."""

    folder: Path
    summary: dict
    rows: list[dict]


@dataclass(frozen=True)
class ReportSources:
    """Everything a report shows, read from one output folder."""

    folder: Path
    kind: str                                   # 'generate' or 'campaign'
    controllers: tuple[ControllerRecord, ...]   # in the design registry's order
    models: dict                                # model name -> Plant, or the reason it is missing
    experiment: ExperimentRecord | None
    campaign: CampaignRecord | None


def _read_json(path: Path) -> dict:
    check_regular_file(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ReportError(f"{path}: cannot read ({exc.strerror})") from None
    except json.JSONDecodeError as exc:
        raise ReportError(f"{path}:{exc.lineno}: invalid JSON ({exc.msg})") from None
    except UnicodeDecodeError as exc:
        raise ReportError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    if not isinstance(data, dict):
        raise ReportError(f"{path}: expected a JSON object")
    return data


def _controller(path: Path) -> ControllerRecord | None:
    """The controller JSON at `path`, or None if it is not one of ours (another *_controller.json)."""
    data = _read_json(path)
    design = data.get("design")
    if data.get("format") != CONTROLLER_FORMAT or not (isinstance(design, str) or "model" in data):
        return None
    if isinstance(design, str) and design not in DESIGNS:
        return None
    for field in ("model", "gamma", "scheduling", "samples", "inputs", "outputs"):
        if field not in data:
            raise ReportError(f"{path}: field '{field}' missing (not a controller JSON of lpvfmu)")
    check_controller(data, path)
    return ControllerRecord(path, data)


def _is_campaign(summary: dict) -> bool:
    return "verdict" in summary and "kinds" in summary


def _campaign_rows(folder: Path) -> list[dict]:
    path = folder / "campaign.csv"
    if not os.path.lexists(path):
        return []
    return read_campaign_csv(path)


def _load_model(record: ControllerRecord) -> Plant | str:
    """The model as the controller JSON records it (its 'model_definition'), or why it cannot be
    shown. Built from the JSON alone, never from the working directory: a report rebuilt
    elsewhere shows the same model (with its actuator limits)."""
    from ..model.loader import BUILTIN_MODEL_NAME, builtin_model, model_from_dict

    data = record.data
    source = str(data.get("source", ""))
    definition = data.get("model_definition")
    if isinstance(definition, dict):
        try:      # named by the file the design was made from, not the JSON it came through
            plant = model_from_dict(definition, source or f"{record.path.name}: model_definition")
        except LpvFmuError as exc:
            return f"{record.path.name}: its model_definition does not load ({exc})"
        return plant
    if source == f"<builtin:{BUILTIN_MODEL_NAME}>":
        return builtin_model()
    return f"{record.path.name} holds no model_definition (written by an older lpvfmu)"


def read_sources(folder: str | Path) -> ReportSources:
    """Read a `generate` or `campaign` output folder.

    Raises ReportError (one line, exit 2) if the folder holds neither."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ReportError(f"{folder}: not a folder")
    summary_path = folder / "summary.json"
    campaign = None
    controller_paths = sorted(folder.glob(CONTROLLER_GLOB))
    if os.path.lexists(summary_path):
        summary = _read_json(summary_path)
        if _is_campaign(summary):
            check_campaign(summary, summary_path)
            campaign = CampaignRecord(folder, summary, _campaign_rows(folder))
            named = (summary.get("fmus") or {}).get("controller_json")
            controller_paths = [Path(named)] if named and Path(named).is_file() else []
    records = [r for r in (_controller(p) for p in controller_paths) if r is not None]
    if campaign is None and not records:
        raise ReportError(f"{folder}: no output of 'lpvfmu generate' (<model>_<design>_controller"
                          f".json) or of 'lpvfmu campaign' (summary.json with a verdict) here")
    order = {name: i for i, name in enumerate(DESIGN_NAMES)}
    records.sort(key=lambda r: (r.model, order[r.design]))
    models: dict = {}
    for r in records:
        if r.model not in models:
            models[r.model] = _load_model(r)
    experiment = None
    exp_summary = folder / "experiment" / "summary.json"
    if campaign is None and os.path.lexists(exp_summary):
        data = _read_json(exp_summary)
        check_experiment(data, exp_summary)
        experiment = ExperimentRecord(exp_summary.parent, data)
    return ReportSources(folder=folder, kind="campaign" if campaign else "generate",
                         controllers=tuple(records), models=models, experiment=experiment,
                         campaign=campaign)
