"""Line and scatter charts drawn straight to PNG with Pillow (the experiment's and the report's figures).

matplotlib spends ~0.1 s per axes on tick and text artists; the report draws 18 axes, which
made the page miss its 2 s. These charts are drawn by Pillow's C line and text primitives at
twice the size and reduced with a box filter (anti-aliased lines): ~15 ms a figure. They hold
what the figures need and nothing more: panels on a grid, log / linear / symlog axes with
decade or 1-2-5 ticks and a light grid, solid, dashed and dotted lines, 'x' markers coloured by
a value (viridis, with a colour bar), a legend, titles and axis labels with units. The font is
DejaVu Sans from matplotlib's data (a dependency already): it has the Greek letters and arrows.

    >>> chart = Chart(panels=(Panel(series=(Series(w, mag_db, label="rho = 0"),),
    ...                             xscale="log", xlabel="frequency [rad/s]", ylabel="[dB]"),),
    ...               width=750, height=460)                              # doctest: +SKIP
    >>> png = render_png(chart)                                           # doctest: +SKIP
"""

from __future__ import annotations

import functools
import importlib.util
import io
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

#: drawn at this multiple of the size, then reduced (anti-aliasing)
SUPERSAMPLE = 2
#: matplotlib's viridis at 0, 1/8, ..., 1 (interpolated linearly in between)
VIRIDIS = np.array([(68, 1, 84), (71, 45, 123), (59, 82, 139), (44, 114, 142), (33, 145, 140),
                    (40, 174, 128), (94, 201, 98), (173, 220, 48), (253, 231, 37)], float)
DASHES = {"solid": None, "dash": (6.0, 3.5), "dot": (1.3, 2.2), "dashdot": (6.0, 2.5, 1.3, 2.5)}
GRID = (225, 225, 225)
INK = (0, 0, 0)
SOFT = (90, 90, 90)


def viridis(t: float) -> tuple[int, int, int]:
    """The colour at t in [0, 1]."""
    t = min(1.0, max(0.0, float(t))) * (len(VIRIDIS) - 1)
    i = min(int(t), len(VIRIDIS) - 2)
    c = VIRIDIS[i] + (t - i) * (VIRIDIS[i + 1] - VIRIDIS[i])
    return tuple(int(round(v)) for v in c)


def hex_color(text: str) -> tuple[int, int, int]:
    text = text.lstrip("#")
    return tuple(int(text[k:k + 2], 16) for k in (0, 2, 4))


@dataclass(frozen=True)
class Series:
    """One line (marker None) or set of markers ('x'); colors: one per point for markers
    coloured by a value."""

    x: np.ndarray
    y: np.ndarray
    color: tuple[int, int, int] = INK
    width: float = 1.3
    dash: str = "solid"
    label: str | None = None
    marker: str | None = None
    colors: Sequence[tuple[int, int, int]] | None = None


@dataclass(frozen=True)
class ColorBar:
    vmin: float
    vmax: float
    label: str


@dataclass(frozen=True)
class Panel:
    series: tuple[Series, ...]
    title: str = ""
    xlabel: str = ""
    ylabel: str = ""
    xscale: str = "linear"            # 'linear', 'log' or 'symlog'
    yscale: str = "linear"
    linthresh: float = 1.0            # symlog: linear within +- linthresh
    ylim: tuple[float | None, float | None] = (None, None)
    legend: str | None = "upper right"  # 'upper|lower left|right' or None
    legend_labels: tuple[str, ...] | None = None   # only these labels (None: all)
    vline: float | None = None         # a vertical line at this x (the imaginary axis)
    colorbar: ColorBar | None = None


@dataclass(frozen=True)
class Chart:
    panels: tuple[Panel, ...]
    width: int
    height: int
    columns: int = 1
    title: str = ""
    share_x: bool = False             # stacked panels: tick labels only on the bottom one


# ---- fonts and text ---------------------------------------------------------------------------

def _font_path() -> str:
    spec = importlib.util.find_spec("matplotlib")
    base = Path(next(iter(spec.submodule_search_locations))) if spec else None
    path = base / "mpl-data" / "fonts" / "ttf" / "DejaVuSans.ttf" if base else None
    return str(path) if path and path.is_file() else ""


@functools.lru_cache(maxsize=None)
def _font(size: float):
    from PIL import ImageFont

    px = int(round(size * SUPERSAMPLE))
    path = _font_path()
    return ImageFont.truetype(path, px) if path else ImageFont.load_default(px)


def _text_size(text: str, size: float) -> tuple[float, float]:
    left, top, right, bottom = _font(size).getbbox(text)
    return right - left, _font(size).getmetrics()[0] + _font(size).getmetrics()[1]


# ---- axes -----------------------------------------------------------------------------------

def _forward(v, scale: str, linthresh: float):
    v = np.asarray(v, float)
    if scale == "log":
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.log10(v)
    if scale == "symlog":
        a = np.abs(v) / linthresh
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(a <= 1.0, v / linthresh, np.sign(v) * (1.0 + np.log10(np.maximum(a, 1.0))))
    return v


def _decade(v: float) -> str:
    if v == 0:
        return "0"
    e = int(round(math.log10(abs(v))))
    sign = "-" if v < 0 else ""
    return sign + ("1" if e == 0 else "10" if e == 1 else f"1e{e}")


def _number(v: float, step: float) -> str:
    if abs(v) < 1e-12 * max(1.0, abs(step)):
        return "0"
    digits = max(0, -int(math.floor(math.log10(step) + 1e-9))) if step < 1 else 0
    return f"{v:.{digits}f}" if abs(v) < 1e5 else f"{v:.3g}"


def _nice_ticks(lo: float, hi: float, n: int = 6) -> tuple[float, float, list[float], float]:
    """(lo, hi) widened to multiples of a 1-2-2.5-5 step, the ticks and the step."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        lo, hi = 0.0, 1.0
    if hi <= lo:
        lo, hi = lo - 1.0, hi + 1.0
    raw = (hi - lo) / n
    mag = 10.0 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw)
    lo2, hi2 = math.floor(lo / step + 1e-9) * step, math.ceil(hi / step - 1e-9) * step
    ticks = [lo2 + k * step for k in range(int(round((hi2 - lo2) / step)) + 1)]
    return lo2, hi2, ticks, step


@dataclass
class _Axis:
    scale: str
    linthresh: float
    lo: float = 0.0                 # in transformed units
    hi: float = 1.0
    ticks: list = field(default_factory=list)     # (transformed position, label)

    def fit(self, values: np.ndarray, lim=(None, None)) -> None:
        v = values[np.isfinite(values)]
        if self.scale == "log":
            v = v[v > 0]
        t = _forward(v, self.scale, self.linthresh) if v.size else np.array([0.0, 1.0])
        t = t[np.isfinite(t)]
        lo, hi = (float(t.min()), float(t.max())) if t.size else (0.0, 1.0)
        if lim[0] is not None:
            lo = max(lo, float(_forward(lim[0], self.scale, self.linthresh)))
        if lim[1] is not None:
            hi = min(hi, float(_forward(lim[1], self.scale, self.linthresh)))
        if self.scale == "linear":
            lo2, hi2, ticks, step = _nice_ticks(lo, hi)
            # a given limit is kept as given (the nice range would widen past it)
            self.lo = max(lo2, lo) if lim[0] is not None else lo2
            self.hi = min(hi2, hi) if lim[1] is not None else hi2
            self.ticks = [(t, _number(t, step)) for t in ticks
                          if self.lo - 1e-9 * step <= t <= self.hi + 1e-9 * step]
            return
        if self.scale == "log":
            lo, hi = math.floor(lo + 1e-9), math.ceil(hi - 1e-9)
            if hi <= lo:
                hi = lo + 1
            every = max(1, int(math.ceil((hi - lo) / 8)))
            self.lo, self.hi = float(lo), float(hi)
            self.ticks = [(float(e), _decade(10.0 ** e)) for e in range(int(lo), int(hi) + 1, every)]
            return
        # symlog: 0, +-linthresh * 10^k; a margin of a third of a decade on both sides
        lo, hi = lo - 0.3, hi + 0.3
        self.lo, self.hi = float(lo), float(hi)
        every = max(1, int(math.ceil((hi - lo) / 8)))
        ticks = []
        for k in range(int(math.ceil(lo)), int(math.floor(hi)) + 1):
            if k == 0:
                ticks.append((0.0, "0"))
            elif k % every == 0 or abs(k) == 1:
                value = math.copysign(self.linthresh * 10.0 ** (abs(k) - 1), k)
                ticks.append((float(k), _decade(value)))
        self.ticks = ticks


# ---- drawing ---------------------------------------------------------------------------------

def _dashed(points: np.ndarray, pattern, scale: float) -> list[np.ndarray]:
    """The 'on' pieces of a polyline (n x 2 pixel coordinates) for a dash pattern."""
    if pattern is None or len(points) < 2:
        return [points]
    seg = np.hypot(*np.diff(points, axis=0).T)
    length = float(seg.sum())
    if length == 0:
        return [points]
    # resample so that no piece is longer than a pixel: the pattern then cuts cleanly
    s = np.concatenate([[0.0], np.cumsum(seg)])
    fine = np.union1d(s, np.linspace(0.0, length, int(length) + 2))
    pts = np.column_stack([np.interp(fine, s, points[:, 0]), np.interp(fine, s, points[:, 1])])
    period = np.array(pattern, float) * scale
    edges = np.cumsum(period)
    phase = np.mod(0.5 * (fine[:-1] + fine[1:]), edges[-1])
    on = (np.searchsorted(edges, phase, side="right") % 2) == 0
    pieces, start = [], None
    for k, flag in enumerate(on):
        if flag and start is None:
            start = k
        elif not flag and start is not None:
            pieces.append(pts[start:k + 1])
            start = None
    if start is not None:
        pieces.append(pts[start:])
    return pieces


def _polylines(draw, px: np.ndarray, color, width: float, dash: str) -> None:
    """Draw px (n x 2), broken where a coordinate is not finite."""
    ok = np.all(np.isfinite(px), axis=1)
    if not ok.any():
        return
    breaks = np.flatnonzero(np.diff(ok.astype(int)) != 0) + 1
    w = max(1, int(round(width * SUPERSAMPLE)))
    for part in np.split(np.arange(len(px)), breaks):
        if not ok[part[0]]:
            continue
        pts = px[part]
        for piece in _dashed(pts, DASHES[dash], width * SUPERSAMPLE):
            if len(piece) >= 2:
                draw.line([tuple(p) for p in piece], fill=color, width=w, joint="curve")


def _text(draw, xy, text: str, size: float, *, anchor: str = "la", fill=INK) -> None:
    draw.text(xy, text, font=_font(size), fill=fill, anchor=anchor)


def _vertical_text(img, center, text: str, size: float) -> None:
    from PIL import Image, ImageDraw

    font = _font(size)
    left, top, right, bottom = font.getbbox(text)
    tile = Image.new("L", (right - left + 4, bottom - top + 4), 0)
    ImageDraw.Draw(tile).text((2 - left, 2 - top), text, font=font, fill=255)
    tile = tile.rotate(90, expand=True)
    x, y = int(center[0] - tile.width / 2), int(center[1] - tile.height / 2)
    img.paste(INK, (x, y), tile)


def _legend(draw, box, entries, size: float, where: str) -> None:
    """entries: (label, color, dash, marker, width)."""
    if not entries:
        return
    s = SUPERSAMPLE
    font = _font(size)
    line_h = (font.getmetrics()[0] + font.getmetrics()[1]) * 1.15
    sample = 22 * s
    text_w = max(font.getlength(e[0]) for e in entries)
    w, h = sample + 10 * s + text_w + 8 * s, line_h * len(entries) + 6 * s
    x0, y0, x1, y1 = box
    left = "left" in where
    lower = "lower" in where
    bx = x0 + 6 * s if left else x1 - 6 * s - w
    by = y1 - 6 * s - h if lower else y0 + 6 * s
    draw.rectangle([bx, by, bx + w, by + h], fill=(255, 255, 255), outline=(200, 200, 200),
                   width=max(1, s))
    for k, (label, color, dash, marker, width) in enumerate(entries):
        cy = by + 3 * s + line_h * (k + 0.5)
        if marker:
            _marker(draw, bx + 4 * s + sample / 2, cy, color)
        else:
            seg = np.array([[bx + 4 * s, cy], [bx + 4 * s + sample, cy]])
            _polylines(draw, seg, color, width, dash)
        draw.text((bx + 4 * s + sample + 6 * s, cy), label, font=font, fill=INK, anchor="lm")


def _marker(draw, x, y, color, r: float = 3.0) -> None:
    r *= SUPERSAMPLE
    w = max(1, SUPERSAMPLE)
    draw.line([(x - r, y - r), (x + r, y + r)], fill=color, width=w)
    draw.line([(x - r, y + r), (x + r, y - r)], fill=color, width=w)


def _panel(img, draw, panel: Panel, box, *, show_xticks: bool, font_size: float) -> None:
    from PIL import Image, ImageDraw

    s = SUPERSAMPLE
    x0, y0, x1, y1 = box
    xa, ya = _Axis(panel.xscale, panel.linthresh), _Axis(panel.yscale, panel.linthresh)
    xs = np.concatenate([np.asarray(q.x, float).ravel() for q in panel.series]) if panel.series else np.array([0.0, 1.0])
    ys = np.concatenate([np.asarray(q.y, float).ravel() for q in panel.series]) if panel.series else np.array([0.0, 1.0])
    if panel.vline is not None:
        xs = np.append(xs, panel.vline)
    xa.fit(xs)
    ya.fit(ys, panel.ylim)
    W, H = x1 - x0, y1 - y0

    def to_px(x, y):
        tx = (_forward(x, xa.scale, xa.linthresh) - xa.lo) / (xa.hi - xa.lo) * W
        ty = H - (_forward(y, ya.scale, ya.linthresh) - ya.lo) / (ya.hi - ya.lo) * H
        return np.column_stack([tx, ty])

    # the plotting area on its own image: clipped at its edges
    area = Image.new("RGB", (int(W), int(H)), (255, 255, 255))
    ad = ImageDraw.Draw(area)
    for t, _ in xa.ticks:
        gx = (t - xa.lo) / (xa.hi - xa.lo) * W
        ad.line([(gx, 0), (gx, H)], fill=GRID, width=s)
    for t, _ in ya.ticks:
        gy = H - (t - ya.lo) / (ya.hi - ya.lo) * H
        ad.line([(0, gy), (W, gy)], fill=GRID, width=s)
    if panel.vline is not None:
        vx = float(to_px(np.array([panel.vline]), np.array([1.0]))[0, 0])
        ad.line([(vx, 0), (vx, H)], fill=INK, width=s)
    for q in panel.series:
        px = to_px(np.asarray(q.x, float), np.asarray(q.y, float))
        if q.marker:
            colors = q.colors or [q.color] * len(px)
            for (mx, my), c in zip(px, colors):
                if math.isfinite(mx) and math.isfinite(my):
                    _marker(ad, mx, my, c)
        else:
            _polylines(ad, px, q.color, q.width, q.dash)
    img.paste(area, (int(x0), int(y0)))
    draw.rectangle([x0, y0, x0 + int(W), y0 + int(H)], outline=INK, width=s)
    tick = 4 * s
    for t, label in xa.ticks:
        gx = x0 + (t - xa.lo) / (xa.hi - xa.lo) * W
        draw.line([(gx, y0 + H), (gx, y0 + H + tick)], fill=INK, width=s)
        if show_xticks:
            _text(draw, (gx, y0 + H + tick + 2 * s), label, font_size, anchor="ma")
    for t, label in ya.ticks:
        gy = y0 + H - (t - ya.lo) / (ya.hi - ya.lo) * H
        draw.line([(x0 - tick, gy), (x0, gy)], fill=INK, width=s)
        _text(draw, (x0 - tick - 2 * s, gy), label, font_size, anchor="rm")
    if panel.title:
        _text(draw, ((x0 + x1) / 2, y0 - 5 * s), panel.title, font_size + 1, anchor="md")
    if panel.xlabel and show_xticks:
        _text(draw, ((x0 + x1) / 2, y0 + H + tick + 4 * s + _font(font_size).size * 1.1),
              panel.xlabel, font_size, anchor="ma")
    if panel.ylabel:
        widest = max((_font(font_size).getlength(lab) for _, lab in ya.ticks), default=0)
        _vertical_text(img, (x0 - tick - 6 * s - widest - _font(font_size).size * 0.6, (y0 + y1) / 2),
                       panel.ylabel, font_size)
    if panel.legend:
        entries, seen = [], set()
        for q in panel.series:
            if q.label and q.label not in seen and (panel.legend_labels is None
                                                    or q.label in panel.legend_labels):
                seen.add(q.label)
                entries.append((q.label, q.color, q.dash, q.marker, q.width))
        _legend(draw, (x0, y0, x0 + W, y0 + H), entries, font_size - 1.5, panel.legend)
    if panel.colorbar:
        _colorbar(img, draw, panel.colorbar, (x1 + 14 * s, y0, x1 + 28 * s, y1), font_size)


def _colorbar(img, draw, bar: ColorBar, box, font_size: float) -> None:
    s = SUPERSAMPLE
    x0, y0, x1, y1 = box
    n = int(y1 - y0)
    for k in range(n):
        draw.line([(x0, y1 - k), (x1, y1 - k)], fill=viridis(k / max(1, n - 1)))
    draw.rectangle([x0, y0, x1, y1], outline=INK, width=s)
    lo, hi, ticks, step = _nice_ticks(bar.vmin, bar.vmax, 5)
    span = bar.vmax - bar.vmin or 1.0
    for t in ticks:
        if bar.vmin - 1e-12 <= t <= bar.vmax + 1e-12:
            gy = y1 - (t - bar.vmin) / span * (y1 - y0)
            draw.line([(x1, gy), (x1 + 4 * s, gy)], fill=INK, width=s)
            _text(draw, (x1 + 6 * s, gy), _number(t, step), font_size, anchor="lm")
    _vertical_text(img, (x1 + 6 * s + 40 * s, (y0 + y1) / 2), bar.label, font_size)


def render_png(chart: Chart, *, font_size: float = 10.0,
               margins: tuple[float, float, float, float] = (62, 14, 40, 52),
               gaps: tuple[float, float] = (58, 30)) -> bytes:
    """The chart as PNG bytes (chart.width x chart.height pixels).

    margins: left, right, top, bottom (pixels around the grid of panels); gaps: between
    columns and rows. A panel with a colour bar keeps 80 pixels on its right for it."""
    from PIL import Image, ImageDraw

    s = SUPERSAMPLE
    img = Image.new("RGB", (chart.width * s, chart.height * s), (255, 255, 255))
    draw = ImageDraw.Draw(img)
    cols = max(1, chart.columns)
    rows = int(math.ceil(len(chart.panels) / cols))
    left, right, top, bottom = (m * s for m in margins)
    if chart.title:
        top += 16 * s
        _text(draw, (chart.width * s / 2, 6 * s), chart.title, font_size + 1, anchor="ma")
    gx, gy = gaps[0] * s, (gaps[1] if not chart.share_x else 16) * s
    if any(p.colorbar for p in chart.panels):
        right += 80 * s
    cell_w = (chart.width * s - left - right - gx * (cols - 1)) / cols
    cell_h = (chart.height * s - top - bottom - gy * (rows - 1)) / rows
    for k, panel in enumerate(chart.panels):
        r, c = divmod(k, cols)
        x0 = left + c * (cell_w + gx)
        y0 = top + r * (cell_h + gy)
        last_row = r == rows - 1 or (k + cols) >= len(chart.panels)
        _panel(img, draw, panel, (int(x0), int(y0), int(x0 + cell_w), int(y0 + cell_h)),
               show_xticks=last_row or not chart.share_x, font_size=font_size)
    img = img.resize((chart.width, chart.height), Image.Resampling.BOX)
    buf = io.BytesIO()
    img.save(buf, format="PNG", compress_level=1)
    return buf.getvalue()
