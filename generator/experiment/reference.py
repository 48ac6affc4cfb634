"""Reference simulations in Python of the closed loop of a Plant and a RealizedController,
built from the model and the synthesis result, not from the FMUs.

(a) `continuous_reference`: the continuous-time closed loop, nonlinear plant and controller
    x_c' = A(rho) x_c + B(rho) e, u = C(rho) x_c + D(rho) e with e = r - y and
    rho = clip(psi(y), P) evaluated continuously (for the li2 primal form K the matrices follow
    rho(t)); solved by LSODA (ODEPACK through `scipy.integrate.odeint`, rtol 1e-10, atol 1e-12;
    or solve_ivp's Radau / BDF), split at the signals' discontinuities.
(b) `sampled_data_reference`: the loop with the co-simulation master's timing and zero-order
    hold. Gauss-Seidel: at t_k read y_k, rho_k = clip(psi(y_k)), u_k = C(rho_k) x_k + D(rho_k) e_k;
    over [t_k, t_k+1] the plant with u_k + d_k held (error-controlled, rtol 1e-12, atol 1e-14)
    and the controller by its exact ZOH discretization at rho_k (the exponential of the
    augmented matrix). Jacobi: the controller output read at t_k still reflects the inputs of
    t_{k-1}: u_k = C(rho_{k-1}) x_k + D(rho_{k-1}) e_{k-1}, with e_{-1} = 0 and
    rho_{-1} = clip(psi(0)) (the FMUs' zero start values of their inputs).

Both run on one of two engines (ENGINES), with the same equations, solvers' tolerances and
results to round-off: 'compiled' evaluates the loop in the C kernel of reference_kernel.py
(plant between samples by Gragg-Bulirsch-Stoer extrapolation; ~0.05 s for a 20 s run at 1 ms),
'python' in lambdified sympy and numpy (plant between samples by scipy's DOP853, controller ZOH
by scipy.linalg.expm; ~5 s). The kernel shares no code with the FMUs it checks.

`compare` gives the largest deviations of a co-simulation from a reference on the same grid.
"""

from __future__ import annotations

import functools
import math
import time as _time
import warnings
import weakref
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np
import scipy.linalg  # scipy.integrate: loaded by scipy on first use, not by importing this module
import sympy as sp

from ..designs import class_of
from ..errors import BuildError, SimulationError
from ..model.plant import ActuatorLimits, Plant
from ..sim.plan import DEFAULT_MODE, EXCHANGE_MODES
from ..sim.results import CoSimResult
from ..sim.signals import Signal, parse_signal, time_grid
from ..synthesis.antiwindup import integrator_directions
from ..synthesis.realization import RealizedController
from .reference_kernel import compiled_loop, scheduling_maps_in_outputs

CONTINUOUS_RTOL = 1e-10
CONTINUOUS_ATOL = 1e-12
#: the continuous reference's budget: right-hand-side evaluations per simulated second. A
#: smooth loop needs a few hundred (the disk's settling li2 run: 450/s; the Duffing's runs
#: fewer); a loop held at an actuator limit, whose saturation and anti-windup switch at every
#: step, made LSODA crawl for 8 s and then give up: past the budget (40000 evaluations, about
#: 0.6 s of work, per 20 s run with the compiled kernel) the reference stops with the reason,
#: reported as its own failure (experiment/runs.py), never as the FMUs'
CONTINUOUS_MAX_RHS_PER_SECOND = 2000
#: the same budget for solve_ivp's methods (Radau, BDF), which need about 10x the evaluations
CONTINUOUS_MAX_RHS_PER_SECOND_SOLVE_IVP = 10 * CONTINUOUS_MAX_RHS_PER_SECOND
PLANT_RTOL = 1e-12
PLANT_ATOL = 1e-14
#: 'compiled': the C kernel of reference_kernel.py; 'python': scipy and lambdified sympy (the
#: first implementation, ~50x slower); 'auto': compiled, or python when no kernel can be built
ENGINES = ("auto", "compiled", "python")


@dataclass(frozen=True, eq=False)
class ReferenceResult:
    """A reference trajectory on `time` (rows) with named columns.

    y, r, e: one column per measured output; u: per control input; d: per disturbance;
    rho_raw: psi(y) before clipping, rho: clipped to P; x: plant states; xc: controller states.
    Sampled-data: the values at t_k are those held over [t_k, t_k+1].
    """

    kind: str                       # 'continuous' or 'sampled-data'
    time: np.ndarray
    x: np.ndarray
    xc: np.ndarray
    y: np.ndarray
    u: np.ndarray
    r: np.ndarray
    d: np.ndarray
    e: np.ndarray
    rho_raw: np.ndarray
    rho: np.ndarray
    names: Mapping[str, tuple[str, ...]]
    stats: Mapping[str, object] = field(default_factory=dict)

    def column(self, name: str) -> np.ndarray:
        """By model name: an output, input, disturbance, state or scheduling variable."""
        for group in ("y", "u", "d", "x", "rho_raw"):
            names = self.names[group]
            if name in names:
                return getattr(self, group)[:, names.index(name)]
        raise KeyError(name)


class _LoopFunctions:
    """Numeric plant and controller functions of the closed loop (scalar math, fast)."""

    def __init__(self, plant: Plant, controller: RealizedController):
        self.plant, self.controller = plant, controller
        inc = controller.incremental
        self.x_syms, self.u_syms = plant.x, plant.u
        self.nx, self.nu, self.ny = len(plant.x), len(plant.u), len(plant.outputs)
        self.nd = len(plant.disturbances)
        self.nc = controller.n_states
        if tuple(inc.input_names) != tuple(o.name for o in plant.outputs):
            raise SimulationError(f"controller inputs {inc.input_names} do not match the plant's "
                                  f"measured outputs {tuple(o.name for o in plant.outputs)}")
        if tuple(inc.output_names) != tuple(v.name for v in plant.inputs):
            raise SimulationError(f"controller outputs {inc.output_names} do not match the "
                                  f"plant's inputs {tuple(v.name for v in plant.inputs)}")
        # disturbance j adds to input i: u_eff = u + Bd d
        self.Bd = np.zeros((self.nu, self.nd))
        unames = [v.name for v in plant.inputs]
        for j, dist in enumerate(plant.disturbances):
            self.Bd[unames.index(dist.adds_to), j] = 1.0
        # scheduling maps are written in the measured outputs; match their symbols by name
        # (and, for li2, in its own control inputs: u = x^_k + D_k e is formed before rho)
        self._ysyms, self._maps = scheduling_maps_in_outputs(plant, controller, with_inputs=True)
        inputs = {v.name for v in plant.inputs}
        self.schedules_on_u = any(inputs & {s.name for s in sp.sympify(m).free_symbols}
                                  for m in self._maps)
        if not self.schedules_on_u:     # the symbols of psi: the outputs only
            self._ysyms = self._ysyms[:self.ny]
        if self.schedules_on_u and not controller.primal_form:
            raise SimulationError(f"controller {inc.design.name}: its scheduling map uses a control "
                                  f"input, but its output depends on rho (an algebraic loop)")
        self.lower = np.asarray(inc.lower, float)
        self.upper = np.asarray(inc.upper, float)
        # u* of the operating point: the controller's output offset (0 without one)
        self.u0 = np.array(getattr(inc, "u_offset", ()) or np.zeros(self.nu), dtype=float)
        self._ss_cache: tuple | None = None

    # lambdified on first use: the compiled engine needs none of them
    @functools.cached_property
    def _f(self):
        return _lambdify(list(self.x_syms) + list(self.u_syms), list(self.plant.f))

    @functools.cached_property
    def _fx(self):
        return _lambdify(list(self.x_syms) + list(self.u_syms),
                         self.plant.f.jacobian(sp.Matrix(self.x_syms)).tolist())

    @functools.cached_property
    def _fu(self):
        return _lambdify(list(self.x_syms) + list(self.u_syms),
                         self.plant.f.jacobian(sp.Matrix(self.u_syms)).tolist())

    @functools.cached_property
    def _h(self):
        return _lambdify(list(self.x_syms), list(self.plant.h2))

    @functools.cached_property
    def _hx(self):
        return _lambdify(list(self.x_syms), self.plant.h2.jacobian(sp.Matrix(self.x_syms)).tolist())

    @functools.cached_property
    def _psi(self):
        return _lambdify(self._ysyms, self._maps)

    # (plain floats into the lambdified code: numpy scalars make its arithmetic slow)
    def f(self, x, u_eff) -> np.ndarray:
        return np.array(self._f(*x.tolist(), *u_eff.tolist()), dtype=float)

    def jac(self, x, u_eff) -> tuple[np.ndarray, np.ndarray]:
        args = x.tolist() + u_eff.tolist()
        return (np.array(self._fx(*args), dtype=float).reshape(self.nx, self.nx),
                np.array(self._fu(*args), dtype=float).reshape(self.nx, self.nu))

    def h(self, x) -> np.ndarray:
        return np.array(self._h(*x.tolist()), dtype=float)

    def hx(self, x) -> np.ndarray:
        return np.array(self._hx(*x.tolist()), dtype=float).reshape(self.ny, self.nx)

    def psi(self, y, u=None) -> np.ndarray:
        """rho before clipping at the outputs y and (maps of u) the controller's output u."""
        args = y.tolist() + (np.asarray(u, float).tolist() if self.schedules_on_u else [])
        return np.array(self._psi(*args), dtype=float).reshape(-1)

    @functools.cached_property
    def _output_map(self):
        # the primal form's u = [0 I] x_c + D_k e: C and D do not depend on rho
        _, _, C, D = self.controller.state_space(np.array(self.lower))
        return C, D

    def scheduled_u(self, xc, e, actuators, u_prev=None, h_prev=0.0):
        """The u a map of the control inputs reads (saturated as the controller outputs it);
        None when the maps use outputs only."""
        if not self.schedules_on_u:
            return None
        C, D = self._output_map
        u = C @ xc + D @ e + self.u0
        if actuators.active:
            u = actuators.saturate(u, u if u_prev is None else u_prev, h_prev)
        return u

    def state_space(self, rho: np.ndarray):
        """(A, B, C, D) at rho, reusing the last evaluation when rho repeats (e.g. clipped)."""
        key = tuple(rho)
        if self._ss_cache is None or self._ss_cache[0] != key:
            self._ss_cache = (key, self.controller.state_space(np.array(rho)))
        return self._ss_cache[1]


class _Actuators:
    """The actuator limits of the loop's control inputs (the model's [inputs.<name>] min, max,
    rate_max, anti_windup), applied as the controller FMU applies them
    (templates/cores/controller_math.c.j2: saturated_output, anti_windup)."""

    def __init__(self, plant: Plant, controller: RealizedController):
        limits = plant.input_limits
        self.active = bool(limits)
        none = ActuatorLimits(anti_windup="none")
        per = [limits.get(v.name, none) for v in plant.inputs]
        self.lower = np.array([lim.min for lim in per], dtype=float)
        self.upper = np.array([lim.max for lim in per], dtype=float)
        self.rate = np.array([lim.rate_max or 0.0 for lim in per], dtype=float)
        self.law = [lim.law(controller.incremental.design) for lim in per]
        self.tracking_time = [lim.tracking_time for lim in per]
        if self.active:
            self.V, self.W = integrator_directions(controller)

    def saturate(self, v: np.ndarray, u_prev: np.ndarray, h_prev: float) -> np.ndarray:
        """v saturated to [min, max] and to u_prev +- rate_max h_prev (none before the first step)."""
        lo, hi = self.lower.copy(), self.upper.copy()
        if h_prev > 0.0:
            rated = self.rate > 0.0
            du = self.rate * h_prev
            lo = np.where(rated & (u_prev - du > lo), u_prev - du, lo)
            hi = np.where(rated & (u_prev + du < hi), u_prev + du, hi)
        return np.where(v < lo, lo, np.where(v > hi, hi, v))

    def anti_windup(self, C: np.ndarray, x: np.ndarray, xnext: np.ndarray, v: np.ndarray,
                    u: np.ndarray, h: float) -> np.ndarray:
        """The step x -> xnext for each saturated input i (clamp: the integrator's step
        dropped while it moves u_i further out; back-calculation: pulled along C_i by
        (1 - exp(-h/T_t)) of the excess)."""
        xnext = np.array(xnext, dtype=float)
        for i, law in enumerate(self.law):
            s = u[i] - v[i]
            if law == "none" or s == 0.0:
                continue
            c = C[i]
            if law == "clamp":
                dz, cv = float(self.W[i] @ (xnext - x)), float(c @ self.V[i])
                if cv * dz * s < 0.0:
                    xnext = xnext - dz * self.V[i]
                continue
            c2 = float(c @ c)
            if c2 > 0.0:
                xnext = xnext + (1.0 - math.exp(-h / self.tracking_time[i])) * s / c2 * c
        return xnext

    def derivative(self, C: np.ndarray, dx: np.ndarray, v: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The continuous-time law on x' (no rate limit): clamp drops the integrator's part of x'
        while it moves u_i further out; back-calculation adds s / (T_t |C_i|^2) C_i."""
        for i, law in enumerate(self.law):
            s = u[i] - v[i]
            if law == "none" or s == 0.0:
                continue
            c = C[i]
            if law == "clamp":
                dz, cv = float(self.W[i] @ dx), float(c @ self.V[i])
                if cv * dz * s < 0.0:
                    dx = dx - dz * self.V[i]
                continue
            c2 = float(c @ c)
            if c2 > 0.0:
                dx = dx + s / (self.tracking_time[i] * c2) * c
        return dx

    def plant_input(self, u: np.ndarray) -> np.ndarray:
        """What the plant FMU's equations see of u: saturated to [min, max]."""
        return np.minimum(np.maximum(u, self.lower), self.upper) if self.active else u


def _lambdify(args, expr):
    """A lambdified function on floats; plain `math` when it can, numpy otherwise."""
    fun = sp.lambdify(args, expr, modules="math")
    try:
        fun(*([0.1] * len(args)))
        return fun
    except (TypeError, NameError, AttributeError):
        return sp.lambdify(args, expr, modules="numpy")


#: the kernel's loop of a controller (with its plant), reused by the next reference of the pair
_LOOPS: "weakref.WeakKeyDictionary[RealizedController, tuple]" = weakref.WeakKeyDictionary()


def _compiled_loop(plant: Plant, controller: RealizedController, engine: str):
    """(CompiledLoop or None, engine description for the stats)."""
    if engine not in ENGINES:
        raise SimulationError(f"unknown reference engine '{engine}' (one of {', '.join(ENGINES)})")
    if engine == "python":
        return None, "python"
    if getattr(controller.incremental, "u_offset", ()):
        # the kernel's controller has no output offset: the Python loop runs it
        if engine == "compiled":
            raise SimulationError("reference kernel: a controller with an operating point's "
                                  "offset u* runs in the Python reference only")
        return None, "python (the controller has an operating point's offset u*)"
    cached = _LOOPS.get(controller)
    if cached is not None and cached[0] is plant:
        return cached[1], "compiled"
    try:
        loop = compiled_loop(plant, controller)
        _LOOPS[controller] = (plant, loop)
        return loop, "compiled"
    except BuildError as exc:
        if engine == "compiled":
            raise SimulationError(f"reference kernel: {exc}") from None
        return None, f"python (no compiled kernel: {exc})"


class _PythonLoop:
    """The continuous loop's right-hand side and Jacobian from _LoopFunctions."""

    def __init__(self, fn: _LoopFunctions):
        self.fn = fn
        self.actuators = _Actuators(fn.plant, fn.controller)

    def rhs(self, z, r, d):
        fn = self.fn
        x, xc = z[:fn.nx], z[fn.nx:]
        y = fn.h(x)
        e = r - y
        A, B, C, D = fn.state_space(np.clip(fn.psi(y, fn.scheduled_u(xc, e, self.actuators)),
                                            fn.lower, fn.upper))
        u = C @ xc + D @ e + fn.u0
        if not self.actuators.active:
            return np.concatenate([fn.f(x, u + fn.Bd @ d), A @ xc + B @ e])
        v, u = u, self.actuators.saturate(u, u, 0.0)
        return np.concatenate([fn.f(x, u + fn.Bd @ d), self.actuators.derivative(C, A @ xc + B @ e, v, u)])

    def jac(self, z, r, d):
        # frozen rho: exact apart from the controller matrices' dependence on rho
        fn = self.fn
        x, xc = z[:fn.nx], z[fn.nx:]
        y = fn.h(x)
        A, B, C, D = fn.state_space(np.clip(fn.psi(y, fn.scheduled_u(xc, r - y, self.actuators)),
                                            fn.lower, fn.upper))
        u = C @ xc + D @ (r - y) + fn.u0
        fx, fu = fn.jac(x, u + fn.Bd @ d)
        hx = fn.hx(x)
        return np.block([[fx - fu @ D @ hx, fu @ C], [-B @ hx, A]])


def _segment_values(signals: tuple[Signal, ...], a: float, b: float):
    """The signals on the segment [a, b) (no breakpoint inside) as a function of t: the value
    for t in [a, b), the left limit at b for t >= b (the solver must not see the jump that
    starts the next segment). Piecewise-constant signals are evaluated once."""
    if all(s.kind == "constant" or s.kind == "step" or
           (s.kind == "table" and s.interpolation == "hold") for s in signals):
        value = np.array([float(s(a)) for s in signals])
        return lambda t: value
    left = np.array([float(s.left_limit(b)) for s in signals])

    def at(t):
        if t >= b:
            return left
        t = max(t, a)
        return np.array([float(s(t)) for s in signals])
    return at


def _signals(sig, n: int, what: str) -> tuple[Signal, ...]:
    if isinstance(sig, (list, tuple)):
        if len(sig) != n:
            raise SimulationError(f"{what}: {len(sig)} signals given, the model has {n}")
        return tuple(parse_signal(s, name=what) for s in sig)
    return tuple(parse_signal(sig, name=what) for _ in range(n))


def _sampled_inputs(plant: Plant, reference, disturbance, n_y: int, n_d: int, start_time: float,
                    stop_time: float, step_size: float, x0):
    """What every sampled-data reference starts from: the communication grid, the reference and
    disturbance samples on it (n x n_y, n x n_d) and the plant's initial state."""
    refs = _signals(reference, n_y, "reference")
    dists = _signals(disturbance, n_d, "disturbance")
    grid = time_grid(start_time, stop_time, step_size)
    n = len(grid)
    r_all = np.column_stack([s(grid) for s in refs]) if refs else np.zeros((n, 0))
    d_all = np.column_stack([s(grid) for s in dists]) if dists else np.zeros((n, 0))
    return grid, r_all, d_all, _initial_plant_state(plant, x0)


def _initial_plant_state(plant: Plant, x0) -> np.ndarray:
    if x0 is None:
        return np.array([s.start for s in plant.states], dtype=float)
    return np.asarray(x0, dtype=float).reshape(len(plant.states))


def _names(plant: Plant, controller: RealizedController) -> dict[str, tuple[str, ...]]:
    return {"y": tuple(o.name for o in plant.outputs), "u": tuple(v.name for v in plant.inputs),
            "d": tuple(v.name for v in plant.disturbances),
            "x": tuple(s.name for s in plant.states),
            "rho_raw": tuple(controller.incremental.scheduling_names)}


def _check_class(controller, reference) -> None:
    """SimulationError unless `reference` is one of the controller's class's references
    (another class, li2x, simulates its loop in its own module)."""
    cls = class_of(controller)
    if reference not in cls.references(controller):
        raise SimulationError(f"a {cls.name} controller's references are its class's "
                              f"(controllers/{cls.name}.py names them)")


def continuous_reference(plant: Plant, controller: RealizedController, *, reference,
                         disturbance=0.0, stop_time: float, t_eval=None, start_time: float = 0.0,
                         x0=None, method: str = "LSODA", rtol: float = CONTINUOUS_RTOL,
                         atol: float = CONTINUOUS_ATOL, engine: str = "auto") -> ReferenceResult:
    """Reference (a): the continuous-time closed loop with rho(t) = clip(psi(y(t))).

    reference: one Signal (or description) for every measured output, or a sequence of them;
    disturbance: likewise for the plant's disturbance inputs. t_eval: output times (default:
    1 ms grid). method: LSODA by default (stiff-switching BDF/Adams in Fortran: about 10x fewer
    right-hand-side evaluations than Radau here, agreeing with Radau to 2e-10 m on the Li2 6 N
    run; driven through odeint, which steps in Fortran); 'Radau' and 'BDF' (solve_ivp) work
    too. The Jacobian given to the solver freezes rho (exact apart from the controller
    matrices' dependence on rho, which only slows Newton's convergence).
    engine: where the right-hand side, the Jacobian and the outputs are evaluated (ENGINES);
    the solver and its tolerances are the same for every engine.
    """
    _check_class(controller, continuous_reference)
    fn = _LoopFunctions(plant, controller)
    compiled, engine_used = _compiled_loop(plant, controller, engine)
    loop = compiled if compiled is not None else _PythonLoop(fn)
    refs = _signals(reference, fn.ny, "reference")
    dists = _signals(disturbance, fn.nd, "disturbance")
    t_eval = np.asarray(t_eval if t_eval is not None else
                        time_grid(start_time, stop_time, 1e-3), dtype=float)
    x_start = _initial_plant_state(plant, x0)
    z = np.concatenate([x_start, np.zeros(fn.nc)])
    breaks = sorted({b for s in refs + dists for b in s.breakpoints(start_time, stop_time)})
    edges = [float(start_time)] + breaks + [float(stop_time)]
    wall0 = _time.perf_counter()
    nfev = njev = nsteps = 0
    per_second = (CONTINUOUS_MAX_RHS_PER_SECOND if method == "LSODA"
                  else CONTINUOUS_MAX_RHS_PER_SECOND_SOLVE_IVP)
    budget = _Budget(per_second * max(float(stop_time) - float(start_time), 1.0), per_second, method)
    states = np.zeros((len(t_eval), len(z)))
    sig_r = np.zeros((len(t_eval), fn.ny))
    sig_d = np.zeros((len(t_eval), fn.nd))

    for seg, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
        last = seg == len(edges) - 2
        r_at, d_at = _segment_values(refs, a, b), _segment_values(dists, a, b)

        def rhs(t, z, r_at=r_at, d_at=d_at):
            budget.spend(t)
            return loop.rhs(z, r_at(t), d_at(t))

        def jac(t, z, r_at=r_at, d_at=d_at):
            return loop.jac(z, r_at(t), d_at(t))

        mask = (t_eval >= a) & ((t_eval < b) | (last & (t_eval <= b)))
        ts = t_eval[mask]
        try:
            if method == "LSODA":
                seg_states, z, seg_stats = _lsoda(rhs, jac, z, a, b, ts, rtol=rtol, atol=atol)
            else:
                seg_states, z, seg_stats = _solve_ivp(rhs, jac, z, a, b, ts, method=method,
                                                      rtol=rtol, atol=atol)
        except (SimulationError, OverflowError, ZeroDivisionError, ValueError) as exc:
            # raised by the right-hand side (the kernel's, or math in the lambdified plant)
            if str(exc).startswith("continuous reference"):
                raise
            raise SimulationError(f"continuous reference on [{a:g}, {b:g}] s: {exc}") from None
        nfev += seg_stats[0]
        njev += seg_stats[1]
        nsteps += seg_stats[2]
        if np.any(mask):
            states[mask] = seg_states
            # outputs at the grid points: right-continuous signals (a point on a jump belongs
            # to the segment that starts there)
            sig_r[mask] = np.column_stack([s(ts) for s in refs]) if refs else 0.0
            sig_d[mask] = np.column_stack([s(ts) for s in dists]) if dists else 0.0

    stats = {"method": method, "rtol": rtol, "atol": atol, "nfev": int(nfev), "njev": int(njev),
             "steps": int(nsteps), "segments": len(edges) - 1, "engine": engine_used}
    if compiled is not None:
        y, rho_raw, u = compiled.outputs(states, sig_r)
        stats["wall_time"] = _time.perf_counter() - wall0
        return _assemble("continuous", fn, t_eval, states, sig_r, sig_d,
                         names=_names(plant, controller), stats=stats, y=y, u=u, rho_raw=rho_raw)
    stats["wall_time"] = _time.perf_counter() - wall0
    return _assemble("continuous", fn, t_eval, states, sig_r, sig_d, names=_names(plant, controller),
                     stats=stats)


class _Budget:
    """Counts the right-hand side's evaluations against `limit`; past it, a SimulationError
    (raised through the solver, which passes a callback's exception on) naming the time."""

    def __init__(self, limit: float, per_second: float, method: str):
        self.limit, self.used, self.per_second, self.method = limit, 0, per_second, method

    def spend(self, t: float) -> None:
        self.used += 1
        if self.used > self.limit:
            raise SimulationError(
                f"continuous reference: stopped at t = {float(t):.4g} s after {self.limit:.0f} "
                f"right-hand-side evaluations ({self.per_second:g} per simulated second, "
                f"{self.method}): the loop switches (actuator limits, anti-windup) or runs away "
                f"faster than the solver can follow")


def _lsoda(rhs, jac, z, a: float, b: float, ts, *, rtol: float, atol: float):
    """LSODA (ODEPACK, through scipy's odeint: the same Fortran solver as solve_ivp's 'LSODA'
    without its per-step Python driver) on [a, b], never stepping past b (tcrit); the states
    at ts by the solver's own interpolation. (states at ts, z(b), (nfev, njev, steps))."""
    inner = ts[(ts > a) & (ts < b)]
    tt = np.concatenate([[a], inner, [b]])
    # hmin a few units of the last place of t: a loop that escapes to infinity in finite time
    # fails at once instead of shrinking its steps without end
    hmin = 64 * np.spacing(max(1.0, abs(a), abs(b)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", scipy.integrate.ODEintWarning)    # reported below
        sol, info = scipy.integrate.odeint(rhs, z, tt, Dfun=jac, tfirst=True, rtol=rtol,
                                           atol=atol, tcrit=[b], hmin=hmin, mxstep=10**6,
                                           full_output=True, printmessg=False)
    if info["message"] != "Integration successful." or not np.all(np.isfinite(sol)):
        raise SimulationError(f"continuous reference: LSODA failed on [{a:g}, {b:g}] s: "
                              f"{info['message']}")
    at = {t: k for k, t in enumerate(tt.tolist())}
    states = sol[[at[t] for t in ts.tolist()]] if len(ts) else np.zeros((0, len(z)))
    stats = (int(info["nfe"][-1]), int(info["nje"][-1]), int(info["nst"][-1]))
    return states, sol[-1], stats


def _solve_ivp(rhs, jac, z, a: float, b: float, ts, *, method: str, rtol: float, atol: float):
    """scipy's solve_ivp with `method` on [a, b], dense output at ts; as _lsoda."""
    sol = scipy.integrate.solve_ivp(rhs, (a, b), z, method=method, rtol=rtol, atol=atol,
                                    jac=jac if method in ("Radau", "BDF") else None,
                                    dense_output=True)
    if sol.status < 0:
        raise SimulationError(f"continuous reference: solve_ivp ({method}) failed on "
                              f"[{a:g}, {b:g}] s: {sol.message}")
    states = sol.sol(ts).T if len(ts) else np.zeros((0, len(z)))
    return states, sol.y[:, -1], (int(sol.nfev), int(sol.njev), len(sol.t) - 1)


def _assemble(kind, fn: _LoopFunctions, t, states, r, d, *, names, stats, y=None, u=None,
              rho_raw=None):
    """Outputs, controller output and scheduling recomputed from the states on the grid
    (those not given)."""
    nx = fn.nx
    x, xc = states[:, :nx], states[:, nx:]
    if y is None:
        y = np.array([fn.h(xi) for xi in x]).reshape(len(t), fn.ny)
    e = r - y
    if rho_raw is None:
        sat = _Actuators(fn.plant, fn.controller)
        rho_raw = np.array([fn.psi(yi, fn.scheduled_u(xi, ei, sat))
                            for yi, xi, ei in zip(y, xc, e)]).reshape(len(t), -1)
    rho = np.clip(rho_raw, fn.lower, fn.upper)
    if u is None:
        u = np.zeros((len(t), fn.nu))
        actuators = _Actuators(fn.plant, fn.controller)
        for k in range(len(t)):
            A, B, C, D = fn.state_space(rho[k])
            u[k] = C @ xc[k] + D @ e[k] + fn.u0
            if actuators.active:
                u[k] = actuators.saturate(u[k], u[k], 0.0)
    return ReferenceResult(kind, np.asarray(t, float), x, xc, y, u, r, d, e, rho_raw, rho,
                           names, dict(stats))


def zoh(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretization: expm([[A, B], [0, 0]] h) = [[Phi, Gamma], [0, I]]."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = scipy.linalg.expm(M * h)
    return E[:n, :n], E[:n, n:]


def sampled_data_reference(plant: Plant, controller: RealizedController, *, reference,
                           disturbance=0.0, stop_time: float, step_size: float,
                           start_time: float = 0.0, x0=None, timing: str = DEFAULT_MODE,
                           rtol: float = PLANT_RTOL, atol: float = PLANT_ATOL,
                           engine: str = "auto") -> ReferenceResult:
    """Reference (b): the sampled-data loop on the master's grid (see the module docstring).

    engine (ENGINES): 'compiled' integrates the plant between samples by Gragg-Bulirsch-Stoer
    extrapolation in C, 'python' by scipy's DOP853, both with the error control of rtol, atol
    (per component: |err| <= atol + rtol |x|); the controller by its exact zero-order hold in
    both."""
    if timing not in EXCHANGE_MODES:
        raise SimulationError(f"unknown timing '{timing}'")
    _check_class(controller, sampled_data_reference)
    fn = _LoopFunctions(plant, controller)
    grid, r_all, d_all, x = _sampled_inputs(plant, reference, disturbance, fn.ny, fn.nd, start_time,
                                            stop_time, step_size, x0)
    n = len(grid)
    compiled, engine_used = _compiled_loop(plant, controller, engine)
    if compiled is not None:
        wall0 = _time.perf_counter()
        states, y, u_rec, rho_rec, kstats = compiled.sampled_data(
            grid, r_all, d_all, x, jacobi=timing == "jacobi", rtol=rtol, atol=atol)
        stats = {"timing": timing, "step_size": step_size, "engine": engine_used,
                 "plant_method": "Gragg-Bulirsch-Stoer", "rtol": rtol, "atol": atol, **kstats,
                 "wall_time": _time.perf_counter() - wall0}
        return _assemble("sampled-data", fn, grid, states, r_all, d_all,
                         names=_names(plant, controller), stats=stats, y=y, u=u_rec,
                         rho_raw=rho_rec)
    xc = np.zeros(fn.nc)
    actuators = _Actuators(plant, controller)
    u_prev, h_prev = np.zeros(fn.nu), 0.0       # the controller FMU's rate-limit memory
    states = np.zeros((n, fn.nx + fn.nc))
    u_rec = np.zeros((n, fn.nu))
    rho_rec = np.zeros((n, len(fn.lower)))
    zoh_cache: dict = {}
    wall0 = _time.perf_counter()
    nfev = 0
    # Jacobi: the controller's held inputs from the previous exchange
    e_prev = np.zeros(fn.ny)
    rho_prev = np.clip(fn.psi(np.zeros(fn.ny), fn.scheduled_u(xc, e_prev, actuators, u_prev, h_prev)),
                       fn.lower, fn.upper)
    for k in range(n):
        y = fn.h(x)
        e = r_all[k] - y
        # the controller's rho at this exchange: its inputs now and (maps of u) the u it forms
        rho_raw = fn.psi(y, fn.scheduled_u(xc, e, actuators, u_prev, h_prev))
        rho = np.clip(rho_raw, fn.lower, fn.upper)
        if timing == "gauss-seidel":
            A, B, C, D = fn.state_space(rho)
            u = C @ xc + D @ e + fn.u0
        else:
            A, B, C, D = fn.state_space(rho_prev)
            u = C @ xc + D @ e_prev + fn.u0
            A, B, C, D = fn.state_space(rho)
        if actuators.active:
            u = actuators.saturate(u, u_prev, h_prev)
        states[k, :fn.nx], states[k, fn.nx:] = x, xc
        u_rec[k], rho_rec[k] = u, rho_raw
        if k == n - 1:
            break
        t0, t1 = grid[k], grid[k + 1]
        u_eff = actuators.plant_input(u) + fn.Bd @ d_all[k]
        # first_step = the whole interval: DOP853's error control shrinks it if needed, and the
        # default initial-step heuristic would cost 3-4 steps per interval
        sol = scipy.integrate.solve_ivp(lambda t, x: fn.f(x, u_eff), (t0, t1), x,  # noqa: B023
                                        method="DOP853", rtol=rtol, atol=atol,
                                        first_step=t1 - t0)
        if sol.status < 0:
            raise SimulationError(f"sampled-data reference: plant integration failed on "
                                  f"[{t0:g}, {t1:g}] s: {sol.message}")
        nfev += sol.nfev
        x = sol.y[:, -1]
        h = t1 - t0
        key = (tuple(rho), h)
        if key not in zoh_cache:
            if len(zoh_cache) > 4096:
                zoh_cache.clear()
            zoh_cache[key] = zoh(A, B, h)
        Phi, Gamma = zoh_cache[key]
        if actuators.active:        # the controller's doStep: at this step's inputs (Jacobi too)
            v = C @ xc + D @ e + fn.u0
            u_now = actuators.saturate(v, u_prev, h_prev)
            xc = actuators.anti_windup(C, xc, Phi @ xc + Gamma @ e, v, u_now, h)
            u_prev, h_prev = u_now, h
        else:
            xc = Phi @ xc + Gamma @ e
        e_prev, rho_prev = e, rho
    stats = {"timing": timing, "step_size": step_size, "engine": engine_used, "plant_method": "DOP853",
             "rtol": rtol, "atol": atol, "nfev": int(nfev),
             "wall_time": _time.perf_counter() - wall0}
    return _assemble("sampled-data", fn, grid, states, r_all, d_all,
                     names=_names(plant, controller), stats=stats, u=u_rec, rho_raw=rho_rec)


@dataclass(frozen=True)
class Deviation:
    """Largest |co-simulation - reference| over the common grid."""

    reference: str
    max_abs_dy: float
    max_abs_du: float
    t_max_dy: float
    t_max_du: float
    points: int

    def to_dict(self) -> dict:
        return {"reference": self.reference, "max_abs_dy": self.max_abs_dy,
                "max_abs_du": self.max_abs_du, "t_max_dy": self.t_max_dy,
                "t_max_du": self.t_max_du, "points": self.points}


def compare(cosim: CoSimResult, ref: ReferenceResult, *, plant_instance: str = "plant",
            controller_instance: str = "controller", until: float | None = None) -> Deviation:
    """max |dy| and max |du| of a co-simulation against a reference, on the co-simulation's
    recorded times (the reference is interpolated linearly if its grid differs); with `until`,
    over the samples at t <= until only."""
    t = cosim.time
    if until is not None:
        t = t[t <= until]
    if len(t) == 0:
        return Deviation(ref.kind, math.nan, math.nan, math.nan, math.nan, 0)
    same = len(ref.time) >= len(t) and np.allclose(ref.time[:len(t)], t, rtol=0, atol=1e-12)

    def ref_on_grid(col: np.ndarray) -> np.ndarray:
        return col[:len(t)] if same else np.interp(t, ref.time, col)

    def worst(group: str, inst: str) -> tuple[float, float]:
        dev = np.zeros(len(t))
        for i, name in enumerate(ref.names[group]):
            dev = np.maximum(dev, np.abs(cosim[f"{inst}.{name}"][:len(t)]
                                         - ref_on_grid(getattr(ref, group)[:, i])))
        k = int(np.argmax(dev))
        return float(dev[k]), float(t[k])

    dy, ty = worst("y", plant_instance)
    du, tu = worst("u", controller_instance)
    return Deviation(ref.kind, dy, du, ty, tu, len(t))
