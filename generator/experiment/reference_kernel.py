"""The compiled kernel of the reference simulations (reference.py): the closed loop of a Plant
and a RealizedController in C, loaded with ctypes.

The C (templates/reference/closed_loop.c.j2) holds the plant's functions f, df/dx, df/du, h2,
dh2/dx and the scheduling map psi, printed by sympy's C99 printer after common-subexpression
elimination, and, written once for every plant, the controller evaluated from its decision data
(the formula of realization.IncrementalController.matrices), the exact zero-order hold, the
plant integrator between samples (Gragg-Bulirsch-Stoer extrapolation) and the sampled-data
loop. It shares no code with the FMU cores on purpose: the references check the FMUs.

One library per plant (the controller is data): compiled once into the user cache
(fmu.object_cache_dir(), key = hash of the compiler and the source) and loaded once per process.

    >>> loop = compiled_loop(builtin_model(), realized)               # doctest: +SKIP
    >>> states, y, u, rho_raw, stats = loop.sampled_data(grid, r, d, x0, jacobi=False,
    ...                                                   rtol=1e-12, atol=1e-14)
"""

from __future__ import annotations

import atexit
import ctypes
import functools
import hashlib
import math
import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import sympy as sp
from sympy.printing.c import C99CodePrinter

from ..designs import class_of
from ..errors import BuildError, SimulationError
from ..fmu.build import c_compiler, object_cache_dir
from ..fmu.codegen import template
from ..fmu.platforms import compiler_version
from ..fmu.text import c_double, c_matrix
from ..model.plant import ActuatorLimits, Plant
from ..synthesis.antiwindup import integrator_directions
from ..synthesis.realization import RealizedController

C_FLAGS = ("-std=c99", "-O2", "-fPIC", "-shared", "-Wall", "-Wextra", "-Werror")
_DOUBLE_P = ctypes.POINTER(ctypes.c_double)


class _Printer(C99CodePrinter):
    """sympy's C99 printer with pi and e as literals (strict C99 has no M_PI)."""

    math_macros: dict = {}      # nor M_SQRT2, M_LN2, M_PI_2, ... (sympy's defaults)

    def _print_Pi(self, expr):  # noqa: ARG002
        return repr(float(sp.pi))

    def _print_Exp1(self, expr):  # noqa: ARG002
        return repr(float(sp.E))


def _assignments(exprs, targets, names) -> list[str]:
    """C statements `target = expr;` with common subexpressions as `const double` locals.

    exprs: sympy expressions; targets: the C lvalues; names: sympy symbol -> C text."""
    exprs = [sp.sympify(e) for e in exprs]
    dummies = {s: sp.Symbol(f"v{i}_", real=True) for i, s in enumerate(names)}
    exprs = [e.xreplace(dummies) for e in exprs]
    printer = _Printer()
    repl, reduced = sp.cse(exprs, symbols=sp.numbered_symbols("c", cls=sp.Symbol), optimizations=None)
    lines = [f"const double {printer.doprint(k)} = {_c(printer, v)};" for k, v in repl]
    lines += [f"{t} = {_c(printer, e)};" for t, e in zip(targets, reduced)]
    text = "\n".join(lines)
    for s, d in dummies.items():
        text = re.sub(rf"\b{d.name}\b", lambda _m, s=s: names[s], text)
    if "Not supported" in text or "not supported" in text:
        raise BuildError("the reference kernel: sympy's C printer cannot print " +
                         next(l for l in lines if "upported" in l))
    return text.splitlines()


def _c(printer, expr) -> str:
    return " ".join(line.strip() for line in printer.doprint(sp.sympify(expr)).splitlines())


def scheduling_maps_in_outputs(plant: Plant, controller: RealizedController, *,
                               with_inputs: bool = False):
    """(output symbols, psi with numeric parameters): the controller's scheduling maps, written
    in the measured outputs, matched to the plant's outputs by name. `with_inputs`: the maps
    may also use the control inputs (li2 schedules on its own u), whose symbols follow the
    outputs' in the returned list."""
    inc = controller.incremental
    ysyms = {o.name: sp.Symbol(o.name, real=True) for o in plant.outputs}
    if with_inputs:
        ysyms.update({v.name: sp.Symbol(v.name, real=True) for v in plant.inputs})
    maps = []
    for m in inc.scheduling_maps:
        m = sp.sympify(m)
        m = m.subs({s: ysyms[s.name] for s in m.free_symbols if s.name in ysyms})
        unknown = [s.name for s in m.free_symbols if s.name not in ysyms]
        if unknown:
            raise SimulationError(f"scheduling map {m} uses {unknown}, not measured outputs")
        maps.append(plant.numeric(m))
    return list(ysyms.values()), maps


def kernel_source(plant: Plant, controller: RealizedController) -> str:
    """The C of the kernel for this plant and the controller's scheduling maps."""
    x, u = list(plant.x), list(plant.u)
    nx, nu, ny = len(x), len(u), len(plant.outputs)
    ysyms, maps = scheduling_maps_in_outputs(plant, controller, with_inputs=True)
    usyms = ysyms[ny:]
    # li2 scheduled on its own u: the kernel forms u = x^_k + Dk e, then rho (scheduling_u)
    psi_on_u = any(set(usyms) & m.free_symbols for m in maps)
    if psi_on_u and not controller.primal_form:
        raise BuildError("a scheduling map of the control inputs needs the li2 (primal) realization")
    psi_names = {s: f"y_[{i}]" for i, s in enumerate(ysyms[:ny])}
    if psi_on_u:
        psi_names |= {s: f"uc_[{i}]" for i, s in enumerate(usyms)}
    f = plant.f
    h2 = plant.h2
    xu_names = {s: f"x_[{i}]" for i, s in enumerate(x)} | {s: f"u_[{i}]" for i, s in enumerate(u)}
    x_names = {s: f"x_[{i}]" for i, s in enumerate(x)}
    fx, fu = f.jacobian(sp.Matrix(x)), f.jacobian(sp.Matrix(u))
    hx = h2.jacobian(sp.Matrix(x))
    context = {
        "plant_name": plant.name, "source": plant.source_name,
        "nx": nx, "nu": nu, "ny": ny, "nd": len(plant.disturbances), "nrho": len(maps),
        "f_code": _assignments(list(f), [f"dx_[{i}]" for i in range(nx)], xu_names),
        "jac_code": _assignments(
            list(fx) + list(fu),
            [f"fx_[{i}]" for i in range(nx * nx)] + [f"fu_[{i}]" for i in range(nx * nu)], xu_names),
        "h_code": _assignments(list(h2), [f"y_[{i}]" for i in range(ny)], x_names),
        "hx_code": _assignments(list(hx), [f"hx_[{i}]" for i in range(ny * nx)], x_names),
        "psi_code": _assignments(maps, [f"rho_[{i}]" for i in range(len(maps))], psi_names),
        "psi_on_u": psi_on_u,
        "limits": _limits_context(plant, controller),
        "injection": class_of(controller).kernel_context(plant, controller),
    }
    return template("reference/closed_loop.c.j2").render(**context)


def injection_context(plant: Plant, controller) -> dict:
    """li2x's part of the kernel (controllers/injection.py): G(y), the antiderivatives of its
    scheduled gains, and dG/dy as C statements."""
    ysyms = {o.name: sp.Symbol(o.name, real=True) for o in plant.outputs}
    exprs = []
    for ch in controller.incremental.channels:
        e = sp.sympify(ch.antiderivative)
        exprs.append(e.xreplace({q: ysyms[q.name] for q in e.free_symbols if q.name in ysyms}))
    names = {q: f"y_[{i}]" for i, q in enumerate(ysyms.values())}
    grads = [sp.diff(e, q) for e in exprs for q in ysyms.values()]
    return {"ng": len(exprs),
            "g_code": _assignments(exprs, [f"g_[{i}]" for i in range(len(exprs))], names),
            "gy_code": _assignments(grads, [f"gy_[{i}]" for i in range(len(grads))], names)}


def _limits_context(plant: Plant, controller: RealizedController) -> dict | None:
    """The actuator limits as the kernel's constants (None: none, and the kernel's C is the one
    without them); the integrator directions from synthesis/antiwindup.py."""
    limits = plant.input_limits
    if not limits:
        return None
    none = ActuatorLimits(anti_windup="none")
    per = [limits.get(v.name, none) for v in plant.inputs]

    def bound(value: float) -> str:
        return c_double(value) if math.isfinite(value) else ("HUGE_VAL" if value > 0 else "-HUGE_VAL")

    law = {"none": "0", "clamp": "1", "back_calculation": "2"}
    V, W = integrator_directions(controller)
    return {"nc": controller.n_states, "lower": ", ".join(bound(v.min) for v in per),
            "upper": ", ".join(bound(v.max) for v in per),
            "rate": ", ".join(c_double(v.rate_max or 0.0) for v in per),
            "law": ", ".join(law[v.law(controller.incremental.design)] for v in per),
            "tracking_time": ", ".join(c_double(v.tracking_time) for v in per),
            "V": c_matrix(V), "W": c_matrix(W)}


@functools.lru_cache(maxsize=None)
def _scratch_dir() -> Path:
    path = Path(tempfile.mkdtemp(prefix="lpvfmu_refkernel_"))
    atexit.register(shutil.rmtree, path, True)
    return path


@functools.lru_cache(maxsize=16)
def _load_library(source: str) -> ctypes.CDLL:
    """Compile `source` (or take it from the cache) and load it."""
    cc = c_compiler()
    key = hashlib.sha256("\0".join([compiler_version(tuple(cc)), " ".join(C_FLAGS), source])
                         .encode()).hexdigest()[:40]
    cache = object_cache_dir()
    folder = cache if cache is not None else _scratch_dir()
    lib_path = folder / f"refkernel-{key}.so"
    if not lib_path.is_file():
        try:
            folder.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{lib_path.name}.", suffix=".tmp", dir=folder)
            os.close(fd)
        except OSError:
            folder = _scratch_dir()
            lib_path = folder / f"refkernel-{key}.so"
            fd, tmp = tempfile.mkstemp(prefix=f".{lib_path.name}.", suffix=".tmp", dir=folder)
            os.close(fd)
        c_file = Path(tmp).with_suffix(".c")
        c_file.write_text(source)
        try:
            proc = subprocess.run(cc + list(C_FLAGS) + [str(c_file), "-o", tmp, "-lm"],
                                  capture_output=True, text=True, timeout=300)
        except (OSError, subprocess.TimeoutExpired) as exc:
            Path(tmp).unlink(missing_ok=True)
            raise BuildError(f"cannot compile the reference kernel: {exc}") from None
        finally:
            c_file.unlink(missing_ok=True)
        if proc.returncode != 0:
            Path(tmp).unlink(missing_ok=True)
            raise BuildError("the reference kernel does not compile: " +
                             (proc.stdout + proc.stderr).strip()[:2000])
        os.replace(tmp, lib_path)          # atomic: a concurrent run sees a whole library
    lib = ctypes.CDLL(str(lib_path))
    vp, dp, i, l = ctypes.c_void_p, _DOUBLE_P, ctypes.c_int, ctypes.c_long
    ip = ctypes.POINTER(ctypes.c_int)
    sigs = {
        "ref_new": (vp, [i, i, dp, dp, dp, dp, dp, dp]),
        "ref_free": (None, [vp]),
        "ref_sampled_data": (l, [vp, l, dp, dp, dp, i, ctypes.c_double, ctypes.c_double, dp, dp,
                                 dp, dp, dp, dp, ip]),
        "ref_rhs": (i, [vp, vp, vp, vp, vp]),
        "ref_jac": (i, [vp, vp, vp, vp, vp]),
        "ref_outputs": (l, [vp, l, dp, dp, dp, dp, dp]),
        "ref_state_space": (i, [vp, dp, dp, dp, dp, dp]),
        "ref_zoh": (i, [vp, dp, dp, ctypes.c_double, dp, dp]),
        "ref_plant_advance": (i, [dp, dp, ctypes.c_double, ctypes.c_double, ctypes.c_double, dp, dp]),
        "ref_plant": (None, [dp, dp, dp, dp, dp, dp, dp, dp]),
    }
    # a class's own entry points (li2x: reference_injection.bind_injection) are bound by it
    for name, (res, args) in sigs.items():
        fun = getattr(lib, name)
        fun.restype, fun.argtypes = res, args
    return lib


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(_DOUBLE_P)


def _c_array(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=float)


class CompiledLoop:
    """The closed loop of `plant` and `controller` in the compiled kernel (one C context)."""

    def __init__(self, plant: Plant, controller: RealizedController):
        inc = controller.incremental
        self.nx, self.nu, self.ny = len(plant.x), len(plant.u), len(plant.outputs)
        self.nd = len(plant.disturbances)
        self.nc = controller.n_states
        self.n = inc.order
        self.n_rho = len(inc.scheduling_maps)
        n, nu, ny = self.n, self.nu, self.ny
        d = inc.decision
        shapes = {"X": (d.X, (n, n)), "Y": (d.Y, (n, n)), "A": (inc.A, (n, n)),
                  "B2": (inc.B2, (n, nu)), "C2": (inc.C2, (ny, n)), "Ahat": (d.Ahat, (n, n)),
                  "Chat": (d.Chat, (nu, n))}
        terms = []
        for name, (M, shape) in shapes.items():
            if len(M.terms) != self.n_rho + 1 or any(T.shape != shape for T in M.terms):
                raise SimulationError(f"controller data: {name} has {len(M.terms)} terms of shape "
                                      f"{M.terms[0].shape}, expected {self.n_rho + 1} of {shape}")
            terms.append(np.asarray(M.terms, dtype=float).reshape(-1))
        Bd = np.zeros((nu, max(self.nd, 1)))
        unames = [v.name for v in plant.inputs]
        for j, dist in enumerate(plant.disturbances):
            Bd[unames.index(dist.adds_to), j] = 1.0
        self._keep = [_c_array(np.concatenate(terms)), _c_array(inc.Bk), _c_array(inc.Dk),
                      _c_array(inc.lower), _c_array(inc.upper), _c_array(Bd)]
        if inc.Bk.shape != (n, ny) or inc.Dk.shape != (nu, ny):
            raise SimulationError(f"controller data: Bk {inc.Bk.shape} / Dk {inc.Dk.shape} do not "
                                  f"fit {ny} measured outputs and {nu} inputs")
        self._lib = _load_library(kernel_source(plant, controller))
        ctx = self._lib.ref_new(n, int(controller.primal_form), *(_ptr(a) for a in self._keep))
        if not ctx:
            raise SimulationError("the reference kernel could not allocate its controller data")
        self._ctx = ctypes.c_void_p(ctx)
        self._free = self._lib.ref_free
        nz = self.nx + self.nc
        # fixed buffers of the right-hand side and the Jacobian (the solver calls them often)
        self._z, self._r, self._d = np.zeros(nz), np.zeros(ny), np.zeros(max(self.nd, 1))
        self._dz, self._J = np.zeros(nz), np.zeros((nz, nz))
        self._addr = [a.ctypes.data for a in (self._z, self._r, self._d, self._dz, self._J)]

    def __del__(self):
        ctx = getattr(self, "_ctx", None)
        if ctx is not None and ctx.value:
            self._free(ctx)
            self._ctx = None

    def rhs(self, z, r, d) -> np.ndarray:
        """z' of the continuous loop (a new array)."""
        self._z[:] = z
        self._r[:] = r
        self._d[:len(d)] = d
        pz, pr, pd, pdz, _ = self._addr
        status = self._lib.ref_rhs(self._ctx, pz, pr, pd, pdz)
        if status != 1:
            raise SimulationError(self._controller_failure(z) if status == 0 else
                                  f"the closed loop diverges: its derivatives are not finite at "
                                  f"the plant state {np.asarray(z)[:self.nx].tolist()}")
        return self._dz.copy()

    def jac(self, z, r, d) -> np.ndarray:
        """d z'/dz at frozen rho (a new array)."""
        self._z[:] = z
        self._r[:] = r
        self._d[:len(d)] = d
        pz, pr, pd, _, pJ = self._addr
        if not self._lib.ref_jac(self._ctx, pz, pr, pd, pJ):
            raise SimulationError(self._controller_failure(z))
        return self._J.copy()

    def _controller_failure(self, z) -> str:
        return (f"reference kernel: the controller's I - Y X is singular or its matrices are not "
                f"finite at the plant state {np.asarray(z)[:self.nx].tolist()}")

    def outputs(self, states: np.ndarray, r: np.ndarray):
        """(y, rho_raw, u) at every row of states (N x (nx + nc)), r: N x ny."""
        states, r = _c_array(states), _c_array(r)
        npts = states.shape[0]
        y, rho, u = np.zeros((npts, self.ny)), np.zeros((npts, self.n_rho)), np.zeros((npts, self.nu))
        k = self._lib.ref_outputs(self._ctx, npts, _ptr(states), _ptr(r), _ptr(y), _ptr(rho), _ptr(u))
        if k >= 0:
            raise SimulationError(self._controller_failure(states[k]))
        return y, rho, u

    def sampled_data(self, grid, r, d, x0, *, jacobi: bool, rtol: float, atol: float):
        """The sampled-data loop: (states, y, u, rho_raw, stats); raises SimulationError naming
        the interval where the plant integration or the controller fails."""
        grid, r, x0 = _c_array(grid), _c_array(r), _c_array(x0)
        npts = len(grid)
        dd = np.zeros((npts, max(self.nd, 1)))
        dd[:, :self.nd] = d
        states = np.zeros((npts, self.nx + self.nc))
        y, u = np.zeros((npts, self.ny)), np.zeros((npts, self.nu))
        rho = np.zeros((npts, self.n_rho))
        stats = np.zeros(4)
        code = ctypes.c_int(0)
        k = self._lib.ref_sampled_data(self._ctx, npts, _ptr(grid), _ptr(r), _ptr(dd), int(jacobi),
                                       rtol, atol, _ptr(x0), _ptr(states), _ptr(y), _ptr(u),
                                       _ptr(rho), _ptr(stats), ctypes.byref(code))
        if k >= 0:
            t0, t1 = grid[k], grid[min(k + 1, npts - 1)]
            if code.value == 1:
                raise SimulationError(f"sampled-data reference: plant integration failed on "
                                      f"[{t0:g}, {t1:g}] s: the tolerance cannot be met (state "
                                      f"{states[k, :self.nx].tolist()})")
            raise SimulationError(f"sampled-data reference at t = {t0:g} s: "
                                  + self._controller_failure(states[k]))
        return states, y, u, rho, {"nfev": int(stats[0]), "substeps": int(stats[1]),
                                   "rejected": int(stats[2]), "zoh_evaluations": int(stats[3])}

    # -- for the tests ------------------------------------------------------------------------
    def state_space(self, rho):
        """(A, B, C, D) of the running controller at rho, from the C."""
        nc, ny, nu = self.nc, self.ny, self.nu
        A, B, C, D = np.zeros((nc, nc)), np.zeros((nc, ny)), np.zeros((nu, nc)), np.zeros((nu, ny))
        if not self._lib.ref_state_space(self._ctx, _ptr(_c_array(rho)), _ptr(A), _ptr(B), _ptr(C), _ptr(D)):
            raise SimulationError("reference kernel: the controller fails at rho = "
                                  f"{np.asarray(rho).tolist()}")
        return A, B, C, D

    def zoh(self, A, B, h: float):
        """(Phi, Gamma) of x' = A x + B e (nc states, ny inputs) held over h, from the C."""
        Phi, Gamma = np.zeros((self.nc, self.nc)), np.zeros((self.nc, self.ny))
        if not self._lib.ref_zoh(self._ctx, _ptr(_c_array(A)), _ptr(_c_array(B)), h, _ptr(Phi),
                                 _ptr(Gamma)):
            raise SimulationError("reference kernel: the zero-order hold is not finite")
        return Phi, Gamma

    def plant_advance(self, x0, u, H: float, *, rtol: float, atol: float):
        """(x(H), stats) of the plant from x0 with u held, by the kernel's integrator."""
        x1, stats = np.zeros(self.nx), np.zeros(4)
        if not self._lib.ref_plant_advance(_ptr(_c_array(x0)), _ptr(_c_array(u)), H, rtol, atol,
                                           _ptr(x1), _ptr(stats)):
            raise SimulationError("reference kernel: the plant integration failed")
        return x1, {"nfev": int(stats[0]), "substeps": int(stats[1]), "rejected": int(stats[2])}

    def plant_functions(self, x, u):
        """(f, df/dx, df/du, h2, dh2/dx, psi(h2)) at (x, u), from the C."""
        nx, nu, ny = self.nx, self.nu, self.ny
        out = [np.zeros(nx), np.zeros((nx, nx)), np.zeros((nx, nu)), np.zeros(ny),
               np.zeros((ny, nx)), np.zeros(max(self.n_rho, 1))]
        self._lib.ref_plant(_ptr(_c_array(x)), _ptr(_c_array(u)), *(_ptr(a) for a in out))
        return tuple(out[:5]) + (out[5][:self.n_rho],)


def compiled_loop(plant: Plant, controller: RealizedController) -> CompiledLoop:
    """The closed loop in the compiled kernel; BuildError if it cannot be compiled."""
    return CompiledLoop(plant, controller)
