"""Figures of the experiment (matplotlib, no screen needed).
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..designs import DESIGNS
from ..files import atomic_output
from ..sim.results import CoSimResult

COLORS = {"reference": "#EDB120", "bound": "#D95319"}




def _save(fig, path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    with atomic_output(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=130)
    return path


def plot_time(runs: Mapping[str, CoSimResult], key: str, path: Path, *, title: str,
              ylabel: str, reference: str | None = None) -> Path:
    """One signal of several runs over time (and, dashed, the reference)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.5, 3.6))
    ax = fig.add_subplot()
    for design, res in runs.items():
        known = DESIGNS.get(design)
        # the incremental design's u dashed: it lies on top of the other one in parts
        style = "--" if key.endswith(".u") and known and known.incremental else "-"
        ax.plot(res.time, res[key], style, color=known.color if known else None, lw=1.3,
                label=known.label if known else design)
    if reference:
        any_run = next(iter(runs.values()))
        ax.plot(any_run.time, any_run[reference], "--", color=COLORS["reference"], lw=1.3,
                label="reference $r$")
    ax.set_title(title)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def plot_case(runs: Mapping[str, CoSimResult], outputs: Sequence[tuple[str, str, str]],
              inputs: Sequence[tuple[str, str]], path: Path, *, title: str) -> Path:
    """One case of an experiment for every design: a panel per measured output (with its
    reference, dashed) and a panel per control input, sharing the time axis.

    outputs: (recorded key, axis label, recorded key of its reference); inputs: (key, label)."""
    from matplotlib.figure import Figure

    panels = len(outputs) + len(inputs)
    fig = Figure(figsize=(7.5, 1.9 + 1.7 * panels))
    axes = fig.subplots(panels, 1, sharex=True, squeeze=False)[:, 0]
    any_run = next(iter(runs.values()))
    for ax, (key, label, ref) in zip(axes, outputs):
        for design, res in runs.items():
            _plot_design(ax, res, key, design)
        if ref in any_run.values:
            ax.plot(any_run.time, any_run[ref], "--", color=COLORS["reference"], lw=1.3,
                    label="reference")
        ax.set_ylabel(label)
    for ax, (key, label) in zip(axes[len(outputs):], inputs):
        for design, res in runs.items():
            _plot_design(ax, res, key, design)
        ax.set_ylabel(label)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[0].set_title(title, fontsize=9)
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    return _save(fig, path)


def _plot_design(ax, res: CoSimResult, key: str, design: str) -> None:
    known = DESIGNS.get(design)
    # the incremental design dashed: where both designs agree it lies on top of the other one
    style = "--" if known and known.incremental else "-"
    ax.plot(res.time, res[key], style, color=known.color if known else None, lw=1.2,
            label=known.label if known else design)


def plot_sensitivity(sens: dict, path: Path, *, color: str | None = None) -> Path:
    """|d_in -> e| of a frozen-rho closed loop (`sensitivity.process_sensitivity`), drawn in
    the design's `color`, against the weights' bound."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.5, 4.2))
    ax = fig.add_subplot()
    w = sens["omega"]
    for i, mag in enumerate(sens["magnitude"]):
        ax.semilogx(w, 20 * np.log10(mag), color=color, lw=1.0,
                    alpha=0.45 + 0.55 * i / max(1, len(sens["rho"]) - 1),
                    label=(r"$d_\mathrm{in} \to e$, $\mathcal{L}_2$ closed loop, frozen $\rho$ = "
                           + ", ".join(f"{r:g}" for r in sens["rho"])) if i == 0 else None)
    ax.semilogx(w, 20 * np.log10(sens["bound"]), "--", color=COLORS["bound"], lw=1.5,
                label=r"$W_1^{-1} W_3^{-1}$")
    ax.set_title(r"Process sensitivity ($d_\mathrm{in} \to e$) of the $\mathcal{L}_2$ closed loop "
                 r"at frozen $\rho$")
    ax.set_xlabel("frequency [rad/s]")
    ax.set_ylabel("magnitude [dB]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    return _save(fig, path)
