"""Figures of the experiment, drawn by charts.py (Pillow; matplotlib took ~0.5 s a figure).
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..designs import DESIGNS
from ..files import atomic_output
from ..sim.results import CoSimResult
from .charts import Chart, Panel, Series, hex_color, render_png

COLORS = {"reference": "#EDB120", "bound": "#D95319"}
#: a design not in the registry
OTHER = "#444444"


def _save(png: bytes, path: Path) -> Path:
    with atomic_output(path, suffix=".png") as tmp:
        tmp.write_bytes(png)
    return path


def _design_series(res: CoSimResult, key: str, design: str, *, dashed: bool,
                   width: float = 1.3) -> Series:
    known = DESIGNS.get(design)
    return Series(res.time, res[key], hex_color(known.color if known else OTHER), width=width,
                  dash="dash" if dashed else "solid", label=known.legend if known else design)


def plot_time(runs: Mapping[str, CoSimResult], key: str, path: Path, *, title: str,
              ylabel: str, reference: str | None = None) -> Path:
    """One signal of several runs over time (and, dashed, the reference)."""
    series = []
    for design, res in runs.items():
        known = DESIGNS.get(design)
        # the incremental design's u dashed: it lies on top of the other one in parts
        series.append(_design_series(res, key, design, dashed=bool(
            key.endswith(".u") and known and known.incremental)))
    if reference:
        any_run = next(iter(runs.values()))
        series.append(Series(any_run.time, any_run[reference], hex_color(COLORS["reference"]),
                             dash="dash", label="reference r"))
    panel = Panel(series=tuple(series), title=title, xlabel="time [s]", ylabel=ylabel,
                  legend="lower right" if key.endswith(".y") else "upper right")
    return _save(render_png(Chart(panels=(panel,), width=975, height=468),
                            margins=(72, 16, 34, 52)), path)


def plot_case(runs: Mapping[str, CoSimResult], outputs: Sequence[tuple[str, str, str]],
              inputs: Sequence[tuple[str, str]], path: Path, *, title: str) -> Path:
    """One case of an experiment for every design: a panel per measured output (with its
    reference, dashed) and a panel per control input, sharing the time axis.

    outputs: (recorded key, axis label, recorded key of its reference); inputs: (key, label)."""
    any_run = next(iter(runs.values()))
    panels = []
    for k, (key, label, ref) in enumerate(outputs):
        # the incremental design dashed: where both designs agree it lies on top of the other
        series = [_design_series(res, key, d, dashed=bool(DESIGNS.get(d) and DESIGNS[d].incremental),
                                 width=1.2) for d, res in runs.items()]
        if ref in any_run.values:
            series.append(Series(any_run.time, any_run[ref], hex_color(COLORS["reference"]),
                                 dash="dash", label="reference"))
        panels.append(Panel(series=tuple(series), title=title if k == 0 else "", ylabel=label,
                            xlabel="time [s]", legend="lower right" if k == 0 else None))
    for key, label in inputs:
        series = [_design_series(res, key, d, dashed=bool(DESIGNS.get(d) and DESIGNS[d].incremental),
                                 width=1.2) for d, res in runs.items()]
        panels.append(Panel(series=tuple(series), ylabel=label, xlabel="time [s]", legend=None))
    n = len(panels)
    return _save(render_png(Chart(panels=tuple(panels), width=975, height=int(247 + 221 * n),
                                  share_x=True), margins=(72, 16, 34, 52)), path)


def plot_sensitivity(sens: dict, path: Path, *, color: str | None = None) -> Path:
    """|d_in -> e| of a frozen-rho closed loop (`sensitivity.process_sensitivity`), drawn in
    the design's `color` (lighter for the lower rho), against the weights' bound."""
    base = np.array(hex_color(color or OTHER), float)
    w = sens["omega"]
    series = []
    n = len(sens["rho"])
    label = ("d_in → e, L2 closed loop, frozen ρ = " + ", ".join(f"{r:g}" for r in sens["rho"]))
    for i, mag in enumerate(sens["magnitude"]):
        alpha = 0.45 + 0.55 * i / max(1, n - 1)
        c = tuple(int(round(v)) for v in alpha * base + (1 - alpha) * 255.0)
        series.append(Series(w, 20 * np.log10(mag), c, width=1.0, label=label if i == 0 else None))
    series.append(Series(w, 20 * np.log10(sens["bound"]), hex_color(COLORS["bound"]), width=1.5,
                         dash="dash", label="1/(|W1| |W3|)"))
    panel = Panel(series=tuple(series), xscale="log", xlabel="frequency [rad/s]",
                  ylabel="magnitude [dB re 1 m/N]",
                  title="Process sensitivity (d_in → e) of the L2 closed loop at frozen ρ",
                  legend="lower right")
    return _save(render_png(Chart(panels=(panel,), width=975, height=546),
                            margins=(72, 16, 34, 52)), path)
