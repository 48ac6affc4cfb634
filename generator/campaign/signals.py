"""The campaign's class of exogenous signals (documented in docs/campaign.md).

One signal is a reference r_i(t) per controller reference input and a physical disturbance
d_in_j(t) per plant disturbance input, each a sum of components with fixed structure, so a
signal is a real parameter vector (what the random campaign draws and the worst-case search
optimizes):

    reference channel (bound R):  two steps at times in [0, 0.75 T] to levels in [-0.6 R, 0.6 R]
                                  (the later step wins), band-limited noise of peak <= 0.2 R and
                                  cut-off 0.05..2 Hz, a linear chirp of amplitude <= 0.2 R from
                                  f0 to f1 in 0.01..3 Hz over the horizon (f0 = f1: a sine)
    disturbance channel (bound D): an offset from t = 0 in [-0.8 D, 0.8 D], a step at a time in
                                  [0, 0.75 T] to a level in [-0.8 D, 0.8 D], band-limited noise
                                  of peak <= 0.2 D and cut-off 0.05..2 Hz

so |r_i| <= R and |d_in_j| <= D by construction (no clipping: a signal is linear in its
amplitudes). Band-limited noise is a sum of 16 sines at frequencies f_c u_m and phases phi_m
drawn from the signal's noise seed, scaled to its peak on the grid. The signal is sampled at
t_k = k h and held over each step, as the co-simulation master holds every input.

Default bounds keep rho able to stay in P: R is half the largest |y_i| for which the scheduling
map stays in P along that output's axis; D = 5 |W3| (the offset and step levels reach 4 |W3|:
d_i = 4, the paper's 6 N for Duffing).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

NOISE_SINES = 16
STEP_WINDOW = 0.75            # steps happen in [0, 0.75 T]: the loop's answer is in the horizon
FREQ_LIMITS = (0.01, 3.0)     # Hz, chirp
CUTOFF_LIMITS = (0.05, 2.0)   # Hz, band-limited noise
#: shares of the bound: reference steps / noise / chirp; disturbance levels / noise
REF_SHARES = (0.6, 0.2, 0.2)
DIST_SHARES = (0.8, 0.2)

REF_FIELDS = ("step1_time", "step1_level", "step2_time", "step2_level", "noise_amp",
              "noise_cutoff", "chirp_amp", "chirp_f0", "chirp_f1")
DIST_FIELDS = ("offset", "step_time", "step_level", "noise_amp", "noise_cutoff")


@dataclass(frozen=True)
class SignalClass:
    """The bounds of the class and the grid it is sampled on."""

    stop_time: float
    step_size: float
    reference_names: tuple[str, ...]     # controller inputs driven by r_i
    reference_max: tuple[float, ...]     # R per reference channel
    disturbance_names: tuple[str, ...]   # plant inputs driven by d_in_j
    disturbance_max: tuple[float, ...]   # D per disturbance channel (physical units)

    @property
    def n_steps(self) -> int:
        return int(round(self.stop_time / self.step_size))

    @property
    def grid(self) -> np.ndarray:
        return self.step_size * np.arange(self.n_steps + 1)

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return tuple([f"{c}_{f}" for c in self.reference_names for f in REF_FIELDS]
                     + [f"{c}_{f}" for c in self.disturbance_names for f in DIST_FIELDS])

    @property
    def size(self) -> int:
        return len(self.parameter_names)

    def bounds(self) -> list[tuple[float, float]]:
        """(low, high) of every parameter, in the order of `parameter_names`."""
        t_hi = STEP_WINDOW * self.stop_time
        out: list[tuple[float, float]] = []
        for R in self.reference_max:
            lv = REF_SHARES[0] * R
            out += [(0.0, t_hi), (-lv, lv), (0.0, t_hi), (-lv, lv), (0.0, REF_SHARES[1] * R),
                    CUTOFF_LIMITS, (0.0, REF_SHARES[2] * R), FREQ_LIMITS, FREQ_LIMITS]
        for D in self.disturbance_max:
            lv = DIST_SHARES[0] * D
            out += [(-lv, lv), (0.0, t_hi), (-lv, lv), (0.0, DIST_SHARES[1] * D), CUTOFF_LIMITS]
        return out

    def draw(self, rng: np.random.Generator) -> np.ndarray:
        """A random member: every parameter uniform in its bounds, then components switched off
        at random (second step w.p. 1/2, noise and chirp w.p. 1/2, disturbance offset w.p. 1/2,
        disturbance step w.p. 1/2, disturbance noise w.p. 2/3), so sums of every subset occur."""
        lo, hi = np.array(self.bounds()).T
        x = lo + (hi - lo) * rng.random(self.size)
        i = 0
        for _ in self.reference_names:
            if rng.random() < 0.5:
                x[i + 3] = x[i + 1]            # no second step
            if rng.random() < 0.5:
                x[i + 4] = 0.0                 # no noise
            if rng.random() < 0.5:
                x[i + 6] = 0.0                 # no chirp
            i += len(REF_FIELDS)
        for _ in self.disturbance_names:
            if rng.random() < 0.5:
                x[i] = 0.0                     # no offset
            if rng.random() < 0.5:
                x[i + 2] = x[i]                # no step
            if rng.random() < 2 / 3:
                x[i + 3] = 0.0                 # no noise
            i += len(DIST_FIELDS)
        return x

    def clip(self, x) -> np.ndarray:
        lo, hi = np.array(self.bounds()).T
        return np.clip(np.asarray(x, float), lo, hi)

    def samples(self, x, noise_seed: int) -> tuple[np.ndarray, np.ndarray]:
        """(r, d_in): (N + 1, channels) samples at t_0..t_N of the member x."""
        h = self.step_size
        return self._members(
            x, noise_seed,
            ref_steps=lambda t, t1, l1, t2, l2: _two_steps(t, 0.0, t1, l1, t2, l2, h),
            dist_step=lambda t, off, ts, lv: np.where(_reached(t, ts, h), lv, off))

    def smooth_samples(self, x, noise_seed: int) -> tuple[np.ndarray, np.ndarray]:
        """The smooth class of the velocity ratio: the member x with every step a C1 transition
        (raised cosine over SMOOTH_TRANSITION s), the disturbance offset entering the same way
        from t = 0, and the whole signal multiplied by a C1 onset window (raised cosine over
        SMOOTH_ONSET s), so w(0) = dw/dt(0) = 0 and the loop starts at rest."""
        r, d = self._members(x, noise_seed, ref_steps=_smooth_two_steps,
                             dist_step=lambda t, off, ts, lv: off + (lv - off) * _rise(t, ts))
        window = _rise(t=self.grid, at=0.0, width=SMOOTH_ONSET)[:, None]
        return r * window, d * window

    def _members(self, x, noise_seed: int, ref_steps, dist_step) -> tuple[np.ndarray, np.ndarray]:
        """(r, d_in) of the member x, its steps shaped by ref_steps / dist_step (held or smooth);
        the noise and the chirp are the same in both classes."""
        x = np.asarray(x, float)
        if x.shape != (self.size,):
            raise ValueError(f"signal parameters: expected {self.size} numbers, got {x.shape}")
        t = self.grid
        r = np.zeros((len(t), len(self.reference_names)))
        d = np.zeros((len(t), len(self.disturbance_names)))
        i = 0
        for c in range(len(self.reference_names)):
            t1, l1, t2, l2, na, nf, ca, f0, f1 = x[i:i + len(REF_FIELDS)]
            r[:, c] = ref_steps(t, t1, l1, t2, l2)
            if na:                         # components switched off cost nothing
                r[:, c] += na * _grid_noise(self.n_steps, self.step_size, float(nf),
                                               (int(noise_seed), 0, c))
            if ca:
                r[:, c] += ca * np.sin(2 * np.pi * (f0 * t + (f1 - f0) * t ** 2
                                                    / (2 * self.stop_time)))
            i += len(REF_FIELDS)
        for c in range(len(self.disturbance_names)):
            off, ts, lv, na, nf = x[i:i + len(DIST_FIELDS)]
            d[:, c] = dist_step(t, off, ts, lv)
            if na:
                d[:, c] += na * _grid_noise(self.n_steps, self.step_size, float(nf),
                                           (int(noise_seed), 1, c))
            i += len(DIST_FIELDS)
        return r, d

    def describe(self) -> dict:
        return {"stop_time": self.stop_time, "step_size": self.step_size,
                "reference": {n: {"max": m, "step_levels": REF_SHARES[0] * m,
                                  "noise_peak": REF_SHARES[1] * m,
                                  "chirp_amplitude": REF_SHARES[2] * m}
                              for n, m in zip(self.reference_names, self.reference_max)},
                "disturbance": {n: {"max": m, "levels": DIST_SHARES[0] * m,
                                    "noise_peak": DIST_SHARES[1] * m}
                                for n, m in zip(self.disturbance_names, self.disturbance_max)},
                "step_times": [0.0, STEP_WINDOW * self.stop_time],
                "chirp_frequencies_hz": list(FREQ_LIMITS), "noise_cutoff_hz": list(CUTOFF_LIMITS),
                "noise_sines": NOISE_SINES, "hold": "zero-order hold on t_k = k h"}


#: the smooth class (velocity ratio): C1 transitions and the onset window, raised cosines [s]
SMOOTH_TRANSITION = 0.2
SMOOTH_ONSET = 0.5


def _rise(t: np.ndarray, at: float, width: float = SMOOTH_TRANSITION) -> np.ndarray:
    """0 before `at`, 1 after at + width, a raised cosine between: C1 (zero slope at both ends)."""
    s = np.clip((t - at) / width, 0.0, 1.0)
    return 0.5 * (1.0 - np.cos(np.pi * s))


def _reached(t: np.ndarray, at: float, h: float) -> np.ndarray:
    # a step time within rounding of a grid point switches at that point
    return t >= at - 1e-9 * h


def _two_steps(t, v0, t1, l1, t2, l2, h) -> np.ndarray:
    if t2 < t1:
        t1, l1, t2, l2 = t2, l2, t1, l1
    return np.where(_reached(t, t2, h), l2, np.where(_reached(t, t1, h), l1, v0))


def _smooth_two_steps(t, t1, l1, t2, l2) -> np.ndarray:
    if t2 < t1:
        t1, l1, t2, l2 = t2, l2, t1, l1
    return l1 * _rise(t, t1) + (l2 - l1) * _rise(t, t2)


@functools.lru_cache(maxsize=64)
def _grid_noise(n_steps: int, step_size: float, cutoff: float, seed: tuple) -> np.ndarray:
    """`_noise` on the class's grid, cached (read-only): a pair task and its pair's velocity
    task, and the search's evaluations (one noise seed), draw the same noise again."""
    s = _noise(step_size * np.arange(n_steps + 1), cutoff, seed)
    s.flags.writeable = False
    return s


def _noise(t: np.ndarray, cutoff: float, seed) -> np.ndarray:
    """Band-limited noise of peak 1 on the grid: 16 sines at frequencies in [0, cutoff] Hz."""
    rng = np.random.default_rng(np.random.SeedSequence([int(s) for s in seed]))
    u = rng.random(NOISE_SINES)
    phase = 2 * np.pi * rng.random(NOISE_SINES)
    s = np.sin(2 * np.pi * cutoff * np.outer(t, u) + phase).sum(axis=1)
    peak = np.max(np.abs(s))
    return s / peak if peak > 0 else s


# ------------------------------------------------------------------------------------------
# Pairs: the unit of the campaign
# ------------------------------------------------------------------------------------------

PAIR_MODES = ("near", "independent")
NEAR_SHARE = 2 / 3                    # of the random pairs
NEAR_EPS = (1e-2, 0.3)                # log-uniform scale of a near pair's perturbation


@dataclass(frozen=True)
class PairSpec:
    """Two signals from the same initial state (the loop at rest).

    near: w_b = w_a + eps w_p (probes the incremental gain along w_a); independent: w_b = w_p.
    """

    index: int
    mode: str
    base: tuple[float, ...]
    pert: tuple[float, ...]
    eps: float
    base_seed: int
    pert_seed: int

    def signals(self, cls: SignalClass) -> tuple[tuple[np.ndarray, np.ndarray],
                                                 tuple[np.ndarray, np.ndarray]]:
        ra, da = cls.samples(self.base, self.base_seed)
        rp, dp = cls.samples(self.pert, self.pert_seed)
        if self.mode == "near":
            return (ra, da), (ra + self.eps * rp, da + self.eps * dp)
        return (ra, da), (rp, dp)

    def to_json(self) -> dict:
        return {"index": self.index, "mode": self.mode, "base": list(self.base),
                "pert": list(self.pert), "eps": self.eps, "base_seed": self.base_seed,
                "pert_seed": self.pert_seed}


def random_pair(cls: SignalClass, seed: int, index: int) -> PairSpec:
    """Pair `index` of the campaign with `seed`: independent of how many pairs are drawn, so
    a larger campaign with the same seed contains the smaller one."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(index)]))
    near = rng.random() < NEAR_SHARE
    base, pert = cls.draw(rng), cls.draw(rng)
    lo, hi = np.log10(NEAR_EPS)
    eps = float(10 ** rng.uniform(lo, hi)) if near else 1.0
    seeds = rng.integers(0, 2 ** 31, size=2)
    return PairSpec(index, "near" if near else "independent", tuple(map(float, base)),
                    tuple(map(float, pert)), eps, int(seeds[0]), int(seeds[1]))
