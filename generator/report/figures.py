"""The report's frozen-rho figures, as PNG bytes (charts.py: Pillow, no matplotlib).

Per design: the singular values of S, KS and T with the inverse weights; the controller's Bode
plot; the poles of the frozen loops over P. One colour per frozen rho (viridis, from the lower
to the upper end of P), the bounds dashed, every axis with its unit.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..experiment.charts import Chart, ColorBar, Panel, Series, render_png, viridis
from .frozen import FrozenAnalysis

BOUND = (0, 0, 0)
INVERSE = (115, 115, 115)


def _db(x) -> np.ndarray:
    return 20 * np.log10(np.maximum(np.asarray(x, float), 1e-300))


def _rho_label(names: Sequence[str], rho) -> str:
    return ", ".join(f"{n} = {r:.3g}" for n, r in zip(names, rho))


def _colors(n: int):
    return [viridis(0.9 * i / max(1, n - 1)) for i in range(n)]


def _ratio(num: str, den: str) -> str:
    return f"{num or '1'}/{den or '1'}"


def sensitivity_figure(a: FrozenAnalysis, title: str, *, y_unit: str = "", u_unit: str = "") -> bytes:
    """sigma(S) with gamma/|W1| and 1/|W1|, sigma(KS) with gamma/|W2| and 1/|W2|, sigma(T);
    y_unit, u_unit: the units of the measured outputs and control inputs (the magnitudes' units
    are their ratios)."""
    colors = _colors(len(a.points))
    w = a.omega
    channels = ([], [], [])
    for p, c in zip(a.points, colors):
        label = _rho_label(a.scheduling_names, p.rho)
        for series, sv in zip(channels, (p.sv_S, p.sv_KS, p.sv_T)):
            series += [Series(w, _db(s), c, label=label) for s in sv]
    for series, mags, name in ((channels[0], a.W1_mag, "W1"), (channels[1], a.W2_mag, "W2")):
        for m in mags:
            series.append(Series(w, _db(a.gamma / m), BOUND, dash="dash",
                                 label=f"γ/|{name}| (bound)"))
            series.append(Series(w, _db(1 / m), INVERSE, width=1.2, dash="dot",
                                 label=f"1/|{name}|"))
    titles = ("S: r → e", "KS: r → u", "T: r → y")
    units = (_ratio(y_unit, y_unit), _ratio(u_unit, y_unit), _ratio(y_unit, y_unit))
    # the last decades of a strictly proper T fall off without limit: show 160 dB below its top
    top = max(float(np.max(_db(p.sv_T))) for p in a.points)
    panels = tuple(Panel(series=tuple(ser), title=t, xlabel="frequency [rad/s]",
                         ylabel=f"singular values [dB re 1 {u}]", xscale="log",
                         ylim=(top - 160.0, None) if k == 2 else (None, None),
                         legend=("lower right", "lower left", None)[k],
                         legend_labels=None if k != 1 else ("γ/|W2| (bound)", "1/|W2|"))
                   for k, (ser, t, u) in enumerate(zip(channels, titles, units)))
    return render_png(Chart(panels=panels, width=1100, height=390, columns=3, title=title))


def bode_figure(a: FrozenAnalysis, title: str, *, y_unit: str = "", u_unit: str = "") -> bytes:
    """|K(jw)| and arg K(jw) per channel u_i <- e_j at the frozen points."""
    colors = _colors(len(a.points))
    w = a.omega
    channels = [(i, j) for i in range(len(a.output_names)) for j in range(len(a.input_names))]
    styles = ("solid", "dash", "dashdot", "dot")
    mag, phase = [], []
    for p, c in zip(a.points, colors):
        for k, (i, j) in enumerate(channels):
            label = _rho_label(a.scheduling_names, p.rho)
            if len(channels) > 1:
                label += f", {a.output_names[i]} ← {a.input_names[j]}"
            ls = styles[k % len(styles)]
            mag.append(Series(w, _db(p.K_mag[i, j]), c, dash=ls, label=label))
            phase.append(Series(w, p.K_phase_deg[i, j], c, dash=ls))
    panels = (Panel(series=tuple(mag), title=title, xscale="log",
                    ylabel=f"magnitude [dB re 1 {_ratio(u_unit, y_unit)}]", legend="lower left"),
              Panel(series=tuple(phase), xscale="log", xlabel="frequency [rad/s]",
                    ylabel="phase [deg]", legend=None))
    return render_png(Chart(panels=panels, width=750, height=500, share_x=True),
                      margins=(70, 14, 30, 52))


def poles_figure(a: FrozenAnalysis, title: str) -> bytes:
    """The poles of the frozen loops (plant with controller) at every grid point of P, coloured
    by the first scheduling variable; symlog axes (the poles span decades)."""
    r = a.pole_rho[:, 0]
    lo, hi = float(r.min()), float(r.max())
    span = hi - lo if hi > lo else 1.0
    re = np.concatenate([p.real for p in a.poles])
    im = np.concatenate([p.imag for p in a.poles])
    rr = np.concatenate([np.full(len(p), r[k]) for k, p in enumerate(a.poles)])
    small = np.abs(np.concatenate([re, im]))
    small = small[small > 0]
    lin = float(10 ** np.floor(np.log10(small.min()))) if small.size else 1.0
    label = (f"frozen {a.scheduling_names[0]} = {a.scheduling_maps[0]}" if a.scheduling_names
             else "frozen rho")
    pts = Series(re, im, viridis(0.5), marker="x", colors=[viridis((v - lo) / span) for v in rr],
                 label=f"loop poles at {len(a.poles)} frozen points of P")
    panel = Panel(series=(pts,), title=title, xlabel="real part [1/s]",
                  ylabel="imaginary part [rad/s]", xscale="symlog", yscale="symlog",
                  linthresh=lin, legend="upper left", vline=0.0,
                  colorbar=ColorBar(lo, lo + span, label))
    return render_png(Chart(panels=(panel,), width=750, height=460), margins=(70, 14, 30, 52))
