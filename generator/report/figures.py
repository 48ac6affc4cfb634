"""The report's frozen-rho figures (matplotlib, Agg, no screen), as PNG bytes.

Per design: the singular values of S, KS and T with the inverse weights; the controller's Bode
plot; the poles of the frozen loops over P. One colour per frozen rho (viridis, from the lower
to the upper end of P), the bounds dashed, every axis with its unit.
"""

from __future__ import annotations

import io
from typing import Sequence

import numpy as np

from .frozen import FrozenAnalysis

DPI = 100


def _decade(v, _pos=None) -> str:
    """A log axis' tick label as plain text ('1e-3', '1', '1e3'): matplotlib's default
    mathtext labels cost most of a figure's drawing time."""
    if v <= 0:
        return ""
    e = int(round(np.log10(v)))
    return "1" if e == 0 else "10" if e == 1 else f"1e{e}"


def _signed_decade(v, _pos=None) -> str:
    return "0" if v == 0 else ("-" if v < 0 else "") + _decade(abs(v))


def _freq_axis(ax) -> None:
    from matplotlib.ticker import FuncFormatter, LogLocator, NullLocator

    ax.set_xscale("log")
    ax.xaxis.set_major_locator(LogLocator(base=10.0, numticks=8))
    ax.xaxis.set_major_formatter(FuncFormatter(_decade))
    # no minor ticks: matplotlib builds each tick as four artists, 8 per decade over ~11 decades
    # was most of a figure's drawing time
    ax.xaxis.set_minor_locator(NullLocator())


def _png(fig) -> bytes:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    # zlib level 1: a fifth of the encoding time of the default 6, files ~3 % larger
    fig.savefig(buf, format="png", dpi=DPI, pil_kwargs={"compress_level": 1})
    return buf.getvalue()


def _db(x) -> np.ndarray:
    return 20 * np.log10(np.maximum(np.asarray(x, float), 1e-300))


def _rho_label(names: Sequence[str], rho) -> str:
    return ", ".join(f"{n} = {r:.3g}" for n, r in zip(names, rho))


def _colors(n: int):
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    return [cmap(0.9 * i / max(1, n - 1)) for i in range(n)]


def _ratio(num: str, den: str) -> str:
    return f"{num or '1'}/{den or '1'}"


def sensitivity_figure(a: FrozenAnalysis, title: str, *, y_unit: str = "", u_unit: str = "") -> bytes:
    """sigma(S) with gamma/|W1| and 1/|W1|, sigma(KS) with gamma/|W2| and 1/|W2|, sigma(T);
    y_unit, u_unit: the units of the measured outputs and control inputs (the magnitudes' units
    are their ratios)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11.0, 3.9))
    axes = fig.subplots(1, 3, sharex=True)
    colors = _colors(len(a.points))
    w = a.omega
    for p, c in zip(a.points, colors):
        label = _rho_label(a.scheduling_names, p.rho)
        for ax, sv in zip(axes, (p.sv_S, p.sv_KS, p.sv_T)):
            for k, s in enumerate(sv):
                ax.plot(w, _db(s), color=c, lw=1.3, label=label if k == 0 else None)
    for i, m in enumerate(a.W1_mag):
        axes[0].plot(w, _db(a.gamma / m), "k--", lw=1.3,
                     label="γ/|W1| (bound)" if i == 0 else None)
        axes[0].plot(w, _db(1 / m), ":", color="0.45", lw=1.2, label="1/|W1|" if i == 0 else None)
    for j, m in enumerate(a.W2_mag):
        axes[1].plot(w, _db(a.gamma / m), "k--", lw=1.3,
                     label="γ/|W2| (bound)" if j == 0 else None)
        axes[1].plot(w, _db(1 / m), ":", color="0.45", lw=1.2, label="1/|W2|" if j == 0 else None)
    titles = ("S: r → e", "KS: r → u", "T: r → y")
    units = (_ratio(y_unit, y_unit), _ratio(u_unit, y_unit), _ratio(y_unit, y_unit))
    for ax, t, u in zip(axes, titles, units):
        _freq_axis(ax)
        ax.set_title(t, fontsize=10)
        ax.set_xlabel("frequency [rad/s]")
        ax.set_ylabel(f"singular values [dB re 1 {u}]")
        ax.grid(True, alpha=0.3)
    # the last decades of a strictly proper T fall off without limit: show 160 dB below its top
    top = max(float(np.max(_db(p.sv_T))) for p in a.points)
    axes[2].set_ylim(bottom=max(axes[2].get_ylim()[0], top - 160.0))
    axes[0].legend(fontsize=7, loc="lower right")
    axes[1].legend(fontsize=7, loc="lower left", handles=axes[1].get_legend_handles_labels()[0][-2:])
    fig.suptitle(title, fontsize=10)
    fig.subplots_adjust(left=0.06, right=0.99, bottom=0.13, top=0.86, wspace=0.28)
    return _png(fig)


def bode_figure(a: FrozenAnalysis, title: str, *, y_unit: str = "", u_unit: str = "") -> bytes:
    """|K(jw)| and arg K(jw) per channel u_i <- e_j at the frozen points."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.5, 5.0))
    mag_ax, ph_ax = fig.subplots(2, 1, sharex=True)
    colors = _colors(len(a.points))
    w = a.omega
    channels = [(i, j) for i in range(len(a.output_names)) for j in range(len(a.input_names))]
    styles = ("-", "--", "-.", ":")
    for p, c in zip(a.points, colors):
        for k, (i, j) in enumerate(channels):
            label = _rho_label(a.scheduling_names, p.rho)
            if len(channels) > 1:
                label += f", {a.output_names[i]} <- {a.input_names[j]}"
            ls = styles[k % len(styles)]
            mag_ax.plot(w, _db(p.K_mag[i, j]), ls, color=c, lw=1.3, label=label)
            ph_ax.plot(w, p.K_phase_deg[i, j], ls, color=c, lw=1.3)
    mag_ax.set_ylabel(f"magnitude [dB re 1 {_ratio(u_unit, y_unit)}]")
    ph_ax.set_ylabel("phase [deg]")
    ph_ax.set_xlabel("frequency [rad/s]")
    for ax in (mag_ax, ph_ax):
        _freq_axis(ax)
        ax.grid(True, alpha=0.3)
    mag_ax.legend(fontsize=7, loc="lower left")
    mag_ax.set_title(title, fontsize=10)
    fig.subplots_adjust(left=0.11, right=0.98, bottom=0.1, top=0.93, hspace=0.12)
    return _png(fig)


def poles_figure(a: FrozenAnalysis, title: str) -> bytes:
    """The poles of the frozen loops (plant with controller) at every grid point of P, coloured
    by the first scheduling variable; symlog axes (the poles span decades)."""
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure
    from matplotlib.ticker import FuncFormatter, NullLocator

    fig = Figure(figsize=(7.5, 4.6))
    ax = fig.add_subplot()
    r = a.pole_rho[:, 0]
    norm = Normalize(vmin=float(r.min()), vmax=float(r.max()) if r.max() > r.min() else r.min() + 1)
    re = np.concatenate([p.real for p in a.poles])
    im = np.concatenate([p.imag for p in a.poles])
    rr = np.concatenate([np.full(len(p), r[k]) for k, p in enumerate(a.poles)])
    sc = ax.scatter(re, im, c=rr, cmap="viridis", norm=norm, s=14, marker="x",
                    label=f"loop poles at {len(a.poles)} frozen points of P")
    cb = fig.colorbar(sc, ax=ax)
    cb.set_label(f"frozen {a.scheduling_names[0]} = {a.scheduling_maps[0]}"
                 if a.scheduling_names else "frozen rho")
    small = np.abs(np.concatenate([re, im]))
    small = small[small > 0]
    lin = float(10 ** np.floor(np.log10(small.min()))) if small.size else 1.0
    ax.set_xscale("symlog", linthresh=lin)
    ax.set_yscale("symlog", linthresh=lin)
    for axis in (ax.xaxis, ax.yaxis):
        axis.set_major_formatter(FuncFormatter(_signed_decade))
        axis.set_minor_locator(NullLocator())
    ax.axvline(0.0, color="k", lw=0.8)
    ax.set_xlabel("real part [1/s]")
    ax.set_ylabel("imaginary part [rad/s]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    ax.set_title(title, fontsize=10)
    fig.subplots_adjust(left=0.11, right=0.99, bottom=0.11, top=0.93)
    return _png(fig)
