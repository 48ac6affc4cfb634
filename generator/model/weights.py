"""Weights from specifications: the one place their transfer functions are computed.

A weight may be written as a transfer function (num/den) or as a specification that is turned
into one here, when the model is loaded, so that every later stage (the generalized plant, the
campaign's norms, the sensitivity plots, the recorded model) reads the same `TransferFunction`.
It lives in the model layer, not in lpv/, because the `Plant` carries the weights' transfer
functions and the loader may not import a later stage.

The conventions are MATLAB's ``makeweight(dcgain, [freq, mag], hfgain)`` (Robust Control
Toolbox), with absolute gains (not dB) and frequencies in rad/s:

* ``dc_gain`` = |W(0)|, ``hf_gain`` = |W(j inf)|;
* ``crossover`` = the frequency freq where |W(j freq)| = ``crossover_gain`` (mag, default 1):
  |W| passes through that magnitude there exactly;
* order n (default 1): W = w1^n with w1 the first-order weight of the n-th roots of the three
  gains, so the asymptotes and the crossover hold exactly; between them the shape is that of
  n equal first-order sections (MATLAB's order-n weight may differ there, never at those three
  points).

The first-order section with g0 = dc_gain, m = crossover_gain, g_inf = hf_gain is
    w1(s) = (g_inf s + g0 b) / (s + b),   b = freq sqrt((m^2 - g_inf^2) / (g0^2 - m^2)),
which needs the gains strictly ordered: g0 < m < g_inf (a rising weight, e.g. W2) or
g0 > m > g_inf (a falling one, e.g. W1).

From a target closed-loop bandwidth wb (rad/s) the tracking wiring's two weights are
(docs/weights.md says why, with the measurements that chose them):
    W1 = makeweight(1e4, [wb, 1], 0.5)   |S| <= 1e-4 at DC, crosses 1 near wb, peak <= 2;
    W2 = makeweight(0.01, [100 wb, 1], 10)   its zero near wb, |W2| = 1 at 100 wb, its roll-off
                                             pole near 1000 wb.
"""

from __future__ import annotations

import math

import numpy as np

from .plant import TransferFunction

#: the keys of a weight written as a specification, in the order docs/model_reference.md lists them
SPEC_KEYS = ("dc_gain", "crossover", "hf_gain", "crossover_gain", "order")


#: the largest order of a weight by specification (beyond it the coefficients lose digits)
MAX_ORDER = 8


#: the weights derived from a bandwidth wb: (dc_gain, crossover / wb, hf_gain) of W1 and W2
BANDWIDTH_W1 = (1e4, 1.0, 0.5)
BANDWIDTH_W2 = (0.01, 100.0, 10.0)


def spec_problem(dc_gain: float, crossover: float, hf_gain: float, crossover_gain: float = 1.0,
                 order: int = 1) -> str | None:
    """Why these numbers give no weight (a sentence), or None when they do."""
    for name, value in (("dc_gain", dc_gain), ("hf_gain", hf_gain)):
        if not (math.isfinite(value) and value >= 0):
            return f"{name} must be a finite gain >= 0 (absolute, not dB), got {value:g}"
    if not (math.isfinite(crossover) and crossover > 0):
        return f"crossover must be a frequency > 0 (rad/s), got {crossover:g}"
    if not (math.isfinite(crossover_gain) and crossover_gain > 0):
        return f"crossover_gain must be a finite gain > 0, got {crossover_gain:g}"
    if not 1 <= order <= MAX_ORDER:
        return f"order must be an integer from 1 to {MAX_ORDER}, got {order}"
    if not (dc_gain < crossover_gain < hf_gain or dc_gain > crossover_gain > hf_gain):
        return (f"the gains must be strictly ordered, dc_gain < crossover_gain < hf_gain (a rising "
                f"weight) or dc_gain > crossover_gain > hf_gain (a falling one); got dc_gain "
                f"{dc_gain:g}, crossover_gain {crossover_gain:g}, hf_gain {hf_gain:g}")
    return None


def makeweight(dc_gain: float, crossover: float, hf_gain: float, crossover_gain: float = 1.0,
               order: int = 1) -> TransferFunction:
    """The weight of the module docstring: |W(0)| = dc_gain, |W(j crossover)| = crossover_gain,
    |W(j inf)| = hf_gain, order `order`.

    Parameters
    ----------
    dc_gain, hf_gain : float
        Low- and high-frequency gains (absolute, >= 0).
    crossover : float
        The frequency (rad/s) where |W| equals `crossover_gain`.
    crossover_gain : float
        MATLAB's `mag` (default 1).
    order : int
        The number of equal first-order sections.

    Returns
    -------
    TransferFunction
        Stable, minimum phase where dc_gain > 0, proper; coefficients in descending powers of s.

    Examples
    --------
    >>> w = makeweight(100.0, 10.0, 0.1)
    >>> round(abs(weight_response(w, 10.0)), 12)
    1.0
    """
    problem = spec_problem(dc_gain, crossover, hf_gain, crossover_gain, order)
    if problem:
        raise ValueError(problem)
    g0, m, ginf = (g ** (1.0 / order) for g in (dc_gain, crossover_gain, hf_gain))
    b = crossover * math.sqrt((m * m - ginf * ginf) / (g0 * g0 - m * m))
    num, den = np.array([1.0]), np.array([1.0])
    for _ in range(order):
        num = np.polymul(num, [ginf, g0 * b])
        den = np.polymul(den, [1.0, b])
    num = np.trim_zeros(num, "f")      # hf_gain = 0: a strictly proper weight
    return TransferFunction(tuple(float(c) for c in num), tuple(float(c) for c in den))


def bandwidth_weights(bandwidth: float) -> tuple[TransferFunction, TransferFunction]:
    """(W1, W2) for a target closed-loop bandwidth (rad/s), module docstring."""
    (g1, f1, h1), (g2, f2, h2) = BANDWIDTH_W1, BANDWIDTH_W2
    return (makeweight(g1, f1 * bandwidth, h1), makeweight(g2, f2 * bandwidth, h2))


def weight_response(tf: TransferFunction, omega):
    """W(j omega) (complex; omega a number or an array, rad/s)."""
    s = 1j * np.asarray(omega, dtype=float)
    return np.polyval(tf.num, s) / np.polyval(tf.den, s)


def crossover_frequency(tf: TransferFunction, gain: float = 1.0) -> float | None:
    """The lowest frequency (rad/s) where |W(j omega)| crosses `gain`, or None when it does not
    (a static weight, or one that stays on one side): the bandwidth a tracking weight W1 asks
    for. Found on a log grid of 1e-8 ... 1e9 rad/s, refined by bisection in log omega."""
    if tf.is_static:
        return None
    omega = np.logspace(-8, 9, 1701)
    side = np.abs(weight_response(tf, omega)) - gain
    change = np.nonzero(np.sign(side[:-1]) * np.sign(side[1:]) < 0)[0]
    if not change.size:
        return None
    lo, hi = math.log(omega[change[0]]), math.log(omega[change[0] + 1])
    f_lo = side[change[0]]
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        f_mid = abs(weight_response(tf, math.exp(mid))) - gain
        if (f_mid < 0) == (f_lo < 0):
            lo, f_lo = mid, f_mid
        else:
            hi = mid
    return math.exp(0.5 * (lo + hi))
