"""External signals: the reference and disturbance inputs of a co-simulation.

A `Signal` is sampled at the communication points and held over each step (zero-order hold);
`parse_signal` reads the command-line syntax (``step:V0:V1:T``, ``constant:V``, a CSV file).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import SimulationError

#: a time within this distance (relative, at least 1 s) of a signal's switching time counts as
#: reached, so a step placed on a grid point switches at that point whatever the rounding of
#: t0 + k h, and an importer that accumulates t += h (1e-10 s of drift over 2e4 steps) switches
#: at the same point; the generated signal-source FMU uses the same value
TIME_TOL = 1e-9

#: the largest CSV signal file read (64 MiB: some 2 million samples); a field may hold at most
#: csv.field_size_limit() characters (131072)
MAX_SIGNAL_FILE_BYTES = 64 * 2**20


@dataclass(frozen=True, eq=False)
class Signal:
    """A scalar input signal of time, right-continuous at its jumps.

    kinds: 'constant' (value), 'step' (before, after, at), 'ramp' (v0, v1, t0, t1),
    'sine' (amplitude, frequency in Hz, offset), 'table' (times, values, interpolation
    'linear' or 'hold'; constant extrapolation; a repeated time is a jump).
    """

    kind: str
    params: tuple[float, ...] = ()
    times: np.ndarray | None = None
    samples: np.ndarray | None = None
    interpolation: str = "linear"
    description: str = ""

    def __call__(self, t):
        return self._eval(np.asarray(t, dtype=float), left=False)

    def left_limit(self, t):
        """The value just before t (differs from the value at t only at a jump)."""
        return self._eval(np.asarray(t, dtype=float), left=True)

    def _eval(self, t: np.ndarray, *, left: bool):
        p = self.params
        if self.kind == "constant":
            out = np.full_like(t, p[0])
        elif self.kind == "step":
            out = np.where(_reached(t, p[2], left), p[1], p[0])
        elif self.kind == "ramp":
            v0, v1, t0, t1 = p
            if t1 <= t0:
                out = np.where(_reached(t, t0, left), v1, v0)
            else:
                out = v0 + (v1 - v0) * np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
        elif self.kind == "sine":
            a, f, off = p
            out = off + a * np.sin(2 * np.pi * f * t)
        elif self.kind == "table":
            out = self._table(t, left)
        else:  # pragma: no cover - parse_signal builds only the kinds above
            raise SimulationError(f"unknown signal kind '{self.kind}'")
        return float(out) if out.ndim == 0 else out

    def _table(self, t: np.ndarray, left: bool) -> np.ndarray:
        ts, vs = self.times, self.samples
        tol = TIME_TOL * max(1.0, float(np.max(np.abs(ts))))
        if self.interpolation == "hold":
            # last sample at or before t (strictly before for the left limit)
            i = np.searchsorted(ts, t - tol, side="left") - 1 if left else \
                np.searchsorted(ts, t + tol, side="right") - 1
            return vs[np.clip(i, 0, len(vs) - 1)]
        # linear between samples; at a repeated time the later sample holds (right-continuous)
        i = np.searchsorted(ts, t - tol, side="left") if left else \
            np.searchsorted(ts, t + tol, side="right")
        i = np.clip(i, 1, len(ts) - 1)
        ta, tb, va, vb = ts[i - 1], ts[i], vs[i - 1], vs[i]
        width = tb - ta
        frac = np.where(width > 0, (t - ta) / np.where(width > 0, width, 1.0), 1.0)
        out = va + (vb - va) * np.clip(frac, 0.0, 1.0)
        out = np.where(t <= ts[0], vs[0], out)
        return np.where(t >= ts[-1] + (0 if not left else tol), vs[-1], out)

    def breakpoints(self, t0: float, t1: float) -> tuple[float, ...]:
        """Times in (t0, t1) where the signal or its slope jumps (where an ODE solver must stop)."""
        p = self.params
        if self.kind == "step":
            pts = [p[2]]
        elif self.kind == "ramp":
            pts = [p[2], p[3]]
        elif self.kind == "table":
            pts = list(self.times)
        else:
            pts = []
        return tuple(sorted({float(x) for x in pts if t0 < x < t1}))


def _reached(t: np.ndarray, at: float, left: bool) -> np.ndarray:
    tol = TIME_TOL * max(1.0, abs(at))
    return t > at + tol if left else t >= at - tol


def constant(value: float) -> Signal:
    value = float(value)
    if not math.isfinite(value):
        raise SimulationError(f"a constant signal must be finite, got {value!r}")
    return Signal("constant", (value,), description=f"constant:{value:g}")


def parse_signal(text: str | float | Signal, *, name: str = "signal") -> Signal:
    """A signal from a short description.

    ``6`` or ``constant:6``; ``step:V0:V1:T`` (V0 before T, V1 from T on); ``ramp:V0:V1:T0:T1``;
    ``sine:AMPLITUDE:FREQUENCY_HZ[:OFFSET]``; ``csv:PATH[:linear|:hold]`` or ``PATH.csv[...]``:
    a CSV file with columns time,value (a header line is optional), interpolated linearly
    between samples by default or held piecewise constant with ``:hold``; constant before the
    first and after the last sample; a repeated time is a jump.
    """
    if isinstance(text, Signal):
        return text
    if isinstance(text, (int, float)):
        if not math.isfinite(text):
            raise SimulationError(f"{name}: signal {text!r}: must be finite")
        return constant(text)
    s = str(text).strip()
    try:
        value = float(s)
    except ValueError:
        pass
    else:
        if not math.isfinite(value):
            raise SimulationError(f"{name}: signal '{text}': must be finite")
        return constant(value)
    interpolation = "linear"
    for suffix in (":linear", ":hold"):
        if s.endswith(suffix):
            interpolation, s = suffix[1:], s[: -len(suffix)]
            break
    if s.startswith("csv:") or s.lower().endswith(".csv"):
        path = Path(s[4:] if s.startswith("csv:") else s)
        times, values = _read_signal_csv(path, name)
        return Signal("table", (), times, values, interpolation, description=str(text))
    kind, _, rest = s.partition(":")
    arity = {"constant": (1,), "step": (3,), "ramp": (4,), "sine": (2, 3)}
    if kind not in arity:
        raise SimulationError(
            f"{name}: unknown signal '{text}' (expected a number, constant:V, step:V0:V1:T, "
            f"ramp:V0:V1:T0:T1, sine:A:F[:OFFSET] or csv:PATH[:linear|:hold])")
    try:
        params = tuple(float(v) for v in rest.split(":")) if rest else ()
    except ValueError:
        raise SimulationError(f"{name}: signal '{text}': parameters must be numbers") from None
    if len(params) not in arity[kind]:
        raise SimulationError(f"{name}: signal '{text}': '{kind}' takes "
                              f"{' or '.join(map(str, arity[kind]))} numbers, got {len(params)}")
    if not all(math.isfinite(v) for v in params):
        raise SimulationError(f"{name}: signal '{text}': parameters must be finite")
    if kind == "sine" and len(params) == 2:
        params += (0.0,)
    return Signal(kind, params, description=str(text))


def _read_signal_csv(path: Path, name: str) -> tuple[np.ndarray, np.ndarray]:
    if not path.exists():
        raise SimulationError(f"{name}: signal file '{path}' not found")
    if not path.is_file():
        raise SimulationError(f"{name}: signal file '{path}' is not a regular file (a folder, "
                              f"device or pipe)")
    if path.stat().st_size > MAX_SIGNAL_FILE_BYTES:
        raise SimulationError(f"{path}: signal file larger than {MAX_SIGNAL_FILE_BYTES} bytes "
                              f"(the limit of a CSV signal)")
    rows, lineno = [], 0
    try:
        # bytes that are not UTF-8 (a Latin-1 degree sign in a spreadsheet's header) are kept
        # as replacement characters: a header is skipped, a number with them is reported below
        with open(path, newline="", encoding="utf-8", errors="replace") as fh:
            for lineno, row in enumerate(csv.reader(fh), start=1):
                if not row or not "".join(row).strip() or row[0].lstrip().startswith("#"):
                    continue
                try:
                    t, v = float(row[0]), float(row[1])
                except (ValueError, IndexError):
                    if not rows and lineno == 1:
                        continue          # header
                    raise SimulationError(f"{path}:{lineno}: expected two numbers "
                                          f"'time,value'") from None
                if not (math.isfinite(t) and math.isfinite(v)):
                    raise SimulationError(f"{path}:{lineno}: non-finite value")
                if rows and t < rows[-1][0]:
                    raise SimulationError(f"{path}:{lineno}: time {t:g} decreases")
                rows.append((t, v))
    except csv.Error as exc:     # a field longer than csv.field_size_limit(), a NUL byte
        raise SimulationError(f"{path}:{lineno + 1}: not a CSV signal ({exc})") from None
    except OSError as exc:
        raise SimulationError(f"{path}: cannot read the signal file ({exc.strerror or exc})") \
            from None
    if not rows:
        raise SimulationError(f"{path}: no samples (expected lines 'time,value')")
    if len(rows) == 1:
        rows.append((rows[0][0] + 1.0, rows[0][1]))
    arr = np.array(rows)
    return arr[:, 0].copy(), arr[:, 1].copy()


def time_grid(start_time: float, stop_time: float, step_size: float) -> np.ndarray:
    """t_k = t0 + k h up to stop_time; a last, shorter step if the span is not a multiple."""
    span = stop_time - start_time
    n = int(math.floor(span / step_size + 1e-9))
    t = start_time + step_size * np.arange(n + 1)
    if stop_time - t[-1] > 1e-9 * step_size:
        t = np.append(t, stop_time)
    return t


def step_sizes(grid: np.ndarray, step_size: float) -> np.ndarray:
    """doStep's h for each step of `grid` (time_grid's): exactly step_size, the last step shorter
    where the span is not a multiple. Not np.diff(grid): (k + 1) h - k h varies in its last bits
    with k, so a run delayed by whole steps would see other step sizes and differ in round-off."""
    steps = np.full(len(grid) - 1, float(step_size))
    if len(steps) and grid[-1] - grid[-2] < step_size * (1 - 1e-9):
        steps[-1] = grid[-1] - grid[-2]
    return steps
