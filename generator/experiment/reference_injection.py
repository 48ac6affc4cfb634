"""Reference simulations of the closed loop with a li2x controller (synthesis/injection.py):
x_k' = Ak x_k + Bv v, u = Ck x_k + Dv v, v = [r; y; G(y)], constant matrices.

The same two references as reference.py, with its solvers and tolerances: (a) continuous, LSODA
on the loop (plant and controller together); (b) sampled-data, the plant between samples with u
held (the reference kernel's Gragg-Bulirsch-Stoer integrator) and the controller by its exact
zero-order hold (scipy's expm, once per step length: A_k is constant). With a compiler both
loops run in the reference kernel (templates/reference/closed_loop.c.j2: ref_inj_sampled_data,
ref_inj_rhs, ref_inj_jac, with G(y) printed by sympy; ~0.05 s for 20 s at 1 ms, the Python loop
took 1-3 s); without one, or with engine='python', in Python (lambdified sympy, scipy's DOP853;
tests/experiment/test_reference.py compares the two). Nothing is shared with the FMU's C.
"""

from __future__ import annotations

import ctypes
import time as _time

import numpy as np
import scipy  # scipy.integrate: loaded by scipy on first use, not by importing this module
import sympy as sp

from ..designs import class_of
from ..errors import BuildError, SimulationError
from ..model.plant import Plant
from ..sim.plan import DEFAULT_MODE, EXCHANGE_MODES
from ..sim.signals import time_grid
from . import reference as ref
from .reference_kernel import _DOUBLE_P, _load_library, _ptr, kernel_source


class _Plant:
    """f, its Jacobians, h2, dh2/dx and psi: from the compiled kernel, else lambdified."""

    def __init__(self, plant: Plant, controller, engine: str):
        # the kernel's li2x loop too when this module simulates the controller's class
        injection = sampled_data_reference in class_of(controller).references(controller)
        self.fn = ref._LoopFunctions(plant, controller)
        self.nx, self.nu, self.ny = self.fn.nx, self.fn.nu, self.fn.ny
        self.lib, self.engine = None, "python"
        if engine != "python":
            try:
                self.lib = _load_library(kernel_source(plant, controller))
                if injection:
                    bind_injection(self.lib)
                self.engine = "compiled"
            except BuildError as exc:
                if engine == "compiled":
                    raise SimulationError(f"reference kernel: {exc}") from None
                self.engine = f"python (no compiled kernel: {exc})"
        n_rho = len(self.fn.lower)
        # fixed buffers and their pointers (the loops call the kernel once or twice per step)
        self._x, self._u, self._x1, self._stats = (np.zeros(self.nx), np.zeros(self.nu),
                                                   np.zeros(self.nx), np.zeros(4))
        self._buf = [np.zeros(self.nx), np.zeros(self.nx * self.nx), np.zeros(self.nx * self.nu),
                     np.zeros(self.ny), np.zeros(self.ny * self.nx), np.zeros(max(n_rho, 1))]
        self._ptrs = [_ptr(a) for a in (self._x, self._u, *self._buf)]
        self._adv = [_ptr(a) for a in (self._x, self._u, self._x1, self._stats)]
        # the controller's constant matrices for the kernel's li2x loops (row-major copies);
        # reference_sampled.py uses the plant's functions alone
        self.nc = controller.n_states
        self.mats = None
        if not injection:
            return
        self.mats = [np.ascontiguousarray(M, dtype=float) for M in controller.gains()]
        self.Bd = np.zeros((self.nu, max(self.fn.nd, 1)))
        self.Bd[:, :self.fn.nd] = self.fn.Bd
        nz = self.nx + self.nc
        self._z, self._r, self._d = np.zeros(nz), np.zeros(self.ny), np.zeros(max(self.fn.nd, 1))
        self._dz, self._J = np.zeros(nz), np.zeros((nz, nz))
        self._loop_args = [*(_ptr(M) for M in self.mats), _ptr(self.Bd),
                           *(a.ctypes.data for a in (self._z, self._r, self._d))]

    def loop_rhs(self, z, r, d) -> np.ndarray:
        """z' of the continuous loop, from the kernel (a new array)."""
        self._z[:], self._r[:] = z, r
        self._d[:len(d)] = d
        if self.lib.ref_inj_rhs(self.nc, *self._loop_args, self._dz.ctypes.data) != 1:
            raise SimulationError(f"the closed loop diverges: its derivatives are not finite at "
                                  f"the plant state {np.asarray(z)[:self.nx].tolist()}")
        return self._dz.copy()

    def loop_jac(self, z, r, d) -> np.ndarray:
        """Its Jacobian (a new array)."""
        self._z[:], self._r[:] = z, r
        self._d[:len(d)] = d
        self.lib.ref_inj_jac(self.nc, *self._loop_args, self._J.ctypes.data)
        return self._J.copy()

    def evaluate(self, x, u_eff):
        """(f, fx, fu, y, hx)."""
        if self.lib is None:
            fn = self.fn
            fx, fu = fn.jac(x, u_eff)
            return fn.f(x, u_eff), fx, fu, fn.h(x), fn.hx(x)
        dx, fx, fu, y, hx, rho = self._buf
        self._x[:], self._u[:] = x, u_eff
        self.lib.ref_plant(*self._ptrs)
        return (dx.copy(), fx.reshape(self.nx, self.nx).copy(), fu.reshape(self.nx, self.nu).copy(),
                y.copy(), hx.reshape(self.ny, self.nx).copy())

    def output(self, x):
        return self.fn.h(x)

    def advance(self, x, u_eff, t0, t1, rtol, atol):
        """(x(t1), nfev) with u_eff held."""
        if self.lib is None:
            sol = scipy.integrate.solve_ivp(lambda t, z: self.fn.f(z, u_eff), (t0, t1), x,
                                            method="DOP853", rtol=rtol, atol=atol, first_step=t1 - t0)
            if sol.status < 0:
                raise SimulationError(f"sampled-data reference: plant integration failed on "
                                      f"[{t0:g}, {t1:g}] s: {sol.message}")
            return sol.y[:, -1], int(sol.nfev)
        self._x[:], self._u[:], self._stats[:] = x, u_eff, 0.0
        px, pu, px1, pst = self._adv
        ok = self.lib.ref_plant_advance(px, pu, t1 - t0, rtol, atol, px1, pst)
        x1, stats = self._x1.copy(), self._stats
        if not ok:
            raise SimulationError(f"sampled-data reference: plant integration failed on "
                                  f"[{t0:g}, {t1:g}] s: the tolerance cannot be met (state {x.tolist()})")
        return x1, int(stats[0])


def _rows(fun, n: int, columns) -> np.ndarray:
    """A numpy-lambdified list-valued function on columns -> n x len(list)."""
    vals = fun(*columns)
    return np.column_stack([np.broadcast_to(np.asarray(v, float), (n,)) for v in vals]) \
        if len(vals) else np.zeros((n, 0))


def _result(kind, pl: _Plant, t, states, r, d, y, u, stats, names):
    fn = pl.fn
    psi = sp.lambdify(fn._ysyms, fn._maps, modules="numpy")
    rho_raw = _rows(psi, len(t), [y[:, i] for i in range(y.shape[1])])
    return ref.ReferenceResult(kind, np.asarray(t, float), states[:, :pl.nx], states[:, pl.nx:], y, u,
                               r, d, r - y, rho_raw, np.clip(rho_raw, fn.lower, fn.upper), names,
                               dict(stats))


def continuous_reference(plant: Plant, controller, *, reference, disturbance=0.0, stop_time: float,
                         t_eval=None, start_time: float = 0.0, x0=None,
                         rtol: float = ref.CONTINUOUS_RTOL, atol: float = ref.CONTINUOUS_ATOL,
                         engine: str = "auto"):
    """Reference (a) for li2x (see reference.continuous_reference)."""
    pl = _Plant(plant, controller, engine)
    Ak, Bv, Ck, Dv = controller.gains()
    Bd = pl.fn.Bd
    refs = ref._signals(reference, pl.ny, "reference")
    dists = ref._signals(disturbance, pl.fn.nd, "disturbance")
    t_eval = np.asarray(t_eval if t_eval is not None else time_grid(start_time, stop_time, 1e-3), float)
    nx = pl.nx
    z = np.concatenate([ref._initial_plant_state(plant, x0), np.zeros(controller.n_states)])

    def rhs_at(z, r, d):
        x, xc = z[:nx], z[nx:]
        v = controller.input_map(r, pl.output(x))
        f = pl.evaluate(x, Ck @ xc + Dv @ v + Bd @ d)[0]
        return np.concatenate([f, Ak @ xc + Bv @ v])

    def jac_at(z, r, d):
        x, xc = z[:nx], z[nx:]
        y = pl.output(x)
        v = controller.input_map(r, y)
        _, fx, fu, _, hx = pl.evaluate(x, Ck @ xc + Dv @ v + Bd @ d)
        dv = controller.input_jacobian(y) @ hx
        return np.block([[fx + fu @ Dv @ dv, fu @ Ck], [Bv @ dv, Ak]])

    if pl.lib is not None:          # the same loop, evaluated in the kernel
        rhs_at, jac_at = pl.loop_rhs, pl.loop_jac

    breaks = sorted({b for s in refs + dists for b in s.breakpoints(start_time, stop_time)})
    edges = [float(start_time)] + breaks + [float(stop_time)]
    states = np.zeros((len(t_eval), len(z)))
    sig_r, sig_d = np.zeros((len(t_eval), pl.ny)), np.zeros((len(t_eval), pl.fn.nd))
    wall0 = _time.perf_counter()
    nfev = njev = nsteps = 0
    for seg, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
        last = seg == len(edges) - 2
        r_at, d_at = ref._segment_values(refs, a, b), ref._segment_values(dists, a, b)

        def rhs(t, z, r_at=r_at, d_at=d_at):
            return rhs_at(z, r_at(t), d_at(t))

        def jac(t, z, r_at=r_at, d_at=d_at):
            return jac_at(z, r_at(t), d_at(t))

        mask = (t_eval >= a) & ((t_eval < b) | (last & (t_eval <= b)))
        ts = t_eval[mask]
        seg_states, z, st = ref._lsoda(rhs, jac, z, a, b, ts, rtol=rtol, atol=atol)
        nfev, njev, nsteps = nfev + st[0], njev + st[1], nsteps + st[2]
        if np.any(mask):
            states[mask] = seg_states
            sig_r[mask] = np.column_stack([s(ts) for s in refs]) if refs else 0.0
            sig_d[mask] = np.column_stack([s(ts) for s in dists]) if dists else 0.0
    h2 = sp.lambdify(list(plant.x), list(plant.h2), modules="numpy")
    y = _rows(h2, len(t_eval), [states[:, i] for i in range(nx)])
    u = states[:, nx:] @ Ck.T + controller.input_map_rows(sig_r, y) @ Dv.T
    stats = {"method": "LSODA", "rtol": rtol, "atol": atol, "nfev": int(nfev), "njev": int(njev),
             "steps": int(nsteps), "segments": len(edges) - 1, "engine": pl.engine,
             "wall_time": _time.perf_counter() - wall0}
    return _result("continuous", pl, t_eval, states, sig_r, sig_d, y, u, stats,
                   ref._names(plant, controller))


def sampled_data_reference(plant: Plant, controller, *, reference, disturbance=0.0,
                           stop_time: float, step_size: float, start_time: float = 0.0, x0=None,
                           timing: str = DEFAULT_MODE, rtol: float = ref.PLANT_RTOL,
                           atol: float = ref.PLANT_ATOL, engine: str = "auto"):
    """Reference (b) for li2x (see reference.sampled_data_reference); Jacobi: the controller
    output read at t_k reflects the inputs of t_{k-1} (v_{-1} = v(0, 0))."""
    if timing not in EXCHANGE_MODES:
        raise SimulationError(f"unknown timing '{timing}'")
    pl = _Plant(plant, controller, engine)
    Ak, Bv, Ck, Dv = controller.gains()
    Bd = pl.fn.Bd
    grid, r_all, d_all, x = ref._sampled_inputs(plant, reference, disturbance, pl.ny, pl.fn.nd,
                                                start_time, stop_time, step_size, x0)
    n = len(grid)
    if pl.lib is not None:
        return _compiled_sampled_data(plant, controller, pl, grid, r_all, d_all, x, timing,
                                      rtol, atol, step_size)
    xc = np.zeros(controller.n_states)
    states = np.zeros((n, pl.nx + len(xc)))
    y_rec, u_rec = np.zeros((n, pl.ny)), np.zeros((n, pl.nu))
    zoh_cache: dict = {}
    v_prev = controller.input_map(np.zeros(pl.ny), np.zeros(pl.ny))
    wall0 = _time.perf_counter()
    nfev = 0
    for k in range(n):
        y = pl.output(x)
        v = controller.input_map(r_all[k], y)
        u = Ck @ xc + Dv @ (v if timing == "gauss-seidel" else v_prev)
        states[k, :pl.nx], states[k, pl.nx:] = x, xc
        y_rec[k], u_rec[k] = y, u
        if k == n - 1:
            break
        t0, t1 = grid[k], grid[k + 1]
        x, fe = pl.advance(x, u + Bd @ d_all[k], t0, t1, rtol, atol)
        nfev += fe
        h = t1 - t0
        if h not in zoh_cache:
            zoh_cache[h] = ref.zoh(Ak, Bv, h)
        Phi, Gamma = zoh_cache[h]
        xc = Phi @ xc + Gamma @ v
        v_prev = v
    stats = {"timing": timing, "step_size": step_size, "engine": pl.engine,
             "plant_method": "Gragg-Bulirsch-Stoer" if pl.lib is not None else "DOP853",
             "rtol": rtol, "atol": atol, "nfev": int(nfev), "wall_time": _time.perf_counter() - wall0}
    return _result("sampled-data", pl, grid, states, r_all, d_all, y_rec, u_rec, stats,
                   ref._names(plant, controller))


def _compiled_sampled_data(plant, controller, pl: _Plant, grid, r_all, d_all, x, timing, rtol,
                           atol, step_size):
    """The sampled-data loop of `sampled_data_reference` in the kernel (ref_inj_sampled_data):
    the same steps, the zero-order hold of every distinct step computed here once (scipy's
    expm, as the Python loop); ~40x faster than the loop in Python."""
    n, nc = len(grid), controller.n_states
    Ak, Bv, Ck, Dv = pl.mats
    # the steps of the grid differ in their last bits (t_k = t0 + k h) and the last one may be
    # shorter: one zero-order hold per step length (to 1e-9 relative), each step its index
    steps = np.diff(grid)
    scale = float(np.max(steps)) if len(steps) else 1.0
    lengths, which = np.unique(np.round(steps / scale, 9), return_inverse=True)
    first = [int(np.flatnonzero(which == j)[0]) for j in range(len(lengths))]
    holds = [ref.zoh(Ak, Bv, float(steps[i])) for i in first] or [ref.zoh(Ak, Bv, 1.0)]
    Phi = np.ascontiguousarray(np.stack([p for p, _ in holds]), dtype=float)
    Gamma = np.ascontiguousarray(np.stack([g for _, g in holds]), dtype=float)
    hold_index = np.zeros(max(n, 1), dtype=np.int32)
    hold_index[:len(which)] = which
    rr = np.ascontiguousarray(r_all, dtype=float).reshape(n, pl.ny)
    dd = np.zeros((n, max(pl.fn.nd, 1)))
    dd[:, :pl.fn.nd] = d_all
    states = np.zeros((n, pl.nx + nc))
    y_rec, u_rec, stats = np.zeros((n, pl.ny)), np.zeros((n, pl.nu)), np.zeros(4)
    code = ctypes.c_int(0)
    wall0 = _time.perf_counter()
    k = pl.lib.ref_inj_sampled_data(
        n, _ptr(np.ascontiguousarray(grid, dtype=float)), _ptr(rr), _ptr(dd),
        int(timing == "jacobi"), rtol, atol, _ptr(np.ascontiguousarray(x, dtype=float)), nc,
        _ptr(Phi), _ptr(Gamma), hold_index.ctypes.data_as(ctypes.POINTER(ctypes.c_int)),
        _ptr(Ck), _ptr(Dv), _ptr(pl.Bd), _ptr(states), _ptr(y_rec),
        _ptr(u_rec), _ptr(stats), ctypes.byref(code))
    if k >= 0:
        t0, t1 = grid[k], grid[min(k + 1, n - 1)]
        raise SimulationError(f"sampled-data reference: plant integration failed on "
                              f"[{t0:g}, {t1:g}] s: the tolerance cannot be met (state "
                              f"{states[k, :pl.nx].tolist()})")
    stats = {"timing": timing, "step_size": step_size, "engine": pl.engine,
             "plant_method": "Gragg-Bulirsch-Stoer", "rtol": rtol, "atol": atol,
             "nfev": int(stats[0]), "wall_time": _time.perf_counter() - wall0}
    return _result("sampled-data", pl, grid, states, r_all, d_all, y_rec, u_rec, stats,
                   ref._names(plant, controller))


def references_for(controller):
    """(sampled_data_reference, continuous_reference or None) of the controller's class
    (controllers/: each class names its own)."""
    return class_of(controller).references(controller)


def bind_injection(lib) -> None:
    """The ctypes signatures of the li2x entry points of a kernel built with its injection
    part (reference_kernel.kernel_source)."""
    vp, dp, i, l = ctypes.c_void_p, _DOUBLE_P, ctypes.c_int, ctypes.c_long
    ip = ctypes.POINTER(ctypes.c_int)
    inj = [i, dp, dp, dp, dp, dp, vp, vp, vp, vp]
    sigs = {"ref_inj_sampled_data": (l, [l, dp, dp, dp, i, ctypes.c_double, ctypes.c_double,
                                         dp, i, dp, dp, ip, dp, dp, dp, dp, dp, dp, dp, ip]),
            "ref_inj_rhs": (i, inj), "ref_inj_jac": (i, inj)}
    for name, (res, args) in sigs.items():
        fun = getattr(lib, name)
        fun.restype, fun.argtypes = res, args
