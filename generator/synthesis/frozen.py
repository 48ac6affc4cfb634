"""A designed controller frozen at one scheduling point rho: its LTI matrices and its closed loop
with the generalized plant, for any controller class.

One function per operation: the public objects (generator/api.py), and anything else that asks
"what is this controller at rho", call these and never look at which class they hold.

* `frozen_controller`: the synthesized dK(rho), the LTI system that the LMIs certify. For l2
  that is the controller itself; the li2 FMU runs its primal realization K, whose frozen
  transfer function is the same (verify.py checks K(jw) = dK(jw)) with one integrator more per
  control input; li2x's dK reads [r; y] (injection.py); a `--sampled` controller is
  discrete-time at its step h, in shift form (sampled.py).
* `frozen_closed_loop`: the lower LFT of the generalized plant at rho with that controller,
  w -> z; its H-infinity norm is what the verification compares with gamma (the lifted
  discrete-time loop of a `--sampled` controller, w~ -> z~).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..designs import class_of
from ..errors import OptionError
from ..lpv.genplant import GeneralizedPlant
from .hinf import closed_loop

#: how far outside [lower, upper] a rho may be (relative to the width) and still count as inside
_RANGE_TOL = 1e-12


@dataclass(frozen=True, eq=False)
class FrozenSystem:
    """An LTI system x' = A x + B u, y = C x + D u (dt None) or x+ = A x + B u (dt = h > 0),
    with the names of its inputs, outputs and states."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float | None
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    states: tuple[str, ...]

    def __iter__(self):
        # unpacks as (A, B, C, D)
        return iter(self.matrices)

    @property
    def matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, C, D)."""
        return self.A, self.B, self.C, self.D

    @property
    def poles(self) -> np.ndarray:
        """The eigenvalues of A (continuous: Re < 0 is stable; discrete: |z| < 1)."""
        return np.linalg.eigvals(self.A) if self.A.size else np.zeros(0, complex)

    def _rows(self) -> list[tuple[str, str]]:
        poles = self.poles
        if self.dt is None:
            time, margin = "continuous time", (f"max Re(pole) {poles.real.max():.4g}"
                                                 if poles.size else "no poles")
        else:
            time, margin = f"discrete time, dt = {self.dt:g} s", (
                f"max |pole| {np.abs(poles).max():.9f}" if poles.size else "no poles")
        shown = ", ".join(f"{p:.4g}" for p in sorted(poles, key=lambda p: (p.real, p.imag))[:4])
        return [("time", time), ("inputs", ", ".join(self.inputs)),
                ("outputs", ", ".join(self.outputs)),
                ("states", f"{len(self.states)}: " + ", ".join(self.states[:6])
                 + (", ..." if len(self.states) > 6 else "")),
                ("poles", f"{margin}; {shown}" + (", ..." if len(poles) > 4 else "")),
                ("matrices", "A {}x{}, B {}x{}, C {}x{}, D {}x{}: unpack as A, B, C, D".format(
                    *self.A.shape, *self.B.shape, *self.C.shape, *self.D.shape))]

    def __repr__(self) -> str:
        lines = ["FrozenSystem"] + [f"  {k:<10}{v}" for k, v in self._rows()]
        return "\n".join(line if len(line) <= 100 else line[:97] + "..." for line in lines)

    def _repr_html_(self) -> str:
        import html
        body = "".join(f"<tr><th style='text-align:left'>{html.escape(k)}</th>"
                       f"<td style='text-align:left'>{html.escape(v)}</td></tr>"
                       for k, v in self._rows())
        return f"<div><b>Frozen LTI system</b><table>{body}</table></div>"


def checked_rho(controller, rho) -> np.ndarray:
    """`rho` as a float vector of the controller's scheduling dimension inside [lower, upper];
    OptionError('rho') naming the range otherwise (outside it no LMI holds)."""
    inc = controller.incremental
    lower, upper = np.asarray(inc.lower, float), np.asarray(inc.upper, float)
    try:
        vec = np.atleast_1d(np.asarray(rho, dtype=float)).reshape(-1)
    except (TypeError, ValueError):
        raise OptionError("rho", f"expected {len(lower)} number(s) "
                          f"({', '.join(inc.scheduling_names)})", repr(rho)) from None
    names = ", ".join(inc.scheduling_names)
    if vec.shape != lower.shape or not np.all(np.isfinite(vec)):
        raise OptionError("rho", f"expected {len(lower)} finite number(s) ({names})", repr(rho))
    slack = _RANGE_TOL * np.maximum(upper - lower, 1.0)
    if np.any(vec < lower - slack) or np.any(vec > upper + slack):
        box = " x ".join(f"[{lo:g}, {hi:g}]" for lo, hi in zip(lower, upper))
        raise OptionError("rho", f"outside the scheduling range {box} of {names}, where the "
                          f"synthesis holds", np.array2string(vec, separator=", "))
    return np.clip(vec, lower, upper)


def frozen_controller(controller, rho) -> FrozenSystem:
    """The controller's dK at the frozen `rho` (module docstring), inputs e = r - y (li2x:
    [r; y]), outputs the control inputs: the controller's class (`designs.class_of`) says how."""
    rho = checked_rho(controller, rho)
    cls = class_of(controller)
    A, B, C, D = cls.frozen(controller, rho)
    inc = controller.incremental
    return FrozenSystem(np.asarray(A, float), np.asarray(B, float), np.asarray(C, float),
                        np.asarray(D, float), cls.step_size(controller),
                        tuple(cls.frozen_inputs(controller)), tuple(inc.output_names),
                        tuple(f"x_k[{i + 1}]" for i in range(A.shape[0])))


def frozen_generalized_plant(gp: GeneralizedPlant, controller, rho) -> dict[str, np.ndarray]:
    """The generalized plant at `rho` as the controller's closed loop uses it: A, B1, B2, C1,
    C2, D11, D12, D21, D22, with C2, D21 of the measurement the controller reads (li2x: [r; y]);
    for a `--sampled` controller the lifted plant at its step h (the class's `frozen_plant`)."""
    return class_of(controller).frozen_plant(gp, controller, checked_rho(controller, rho))


def generalized_plant_system(gp: GeneralizedPlant, controller, rho) -> FrozenSystem:
    """`frozen_generalized_plant` as one system, inputs [w; u], outputs [z; e] (the lifted
    w~, z~ and dt = h of a `--sampled` controller), named."""
    P = frozen_generalized_plant(gp, controller, rho)
    k = frozen_controller(controller, rho)
    nu = P["B2"].shape[1]
    A, B = P["A"], np.hstack([P["B1"], P["B2"]])
    C = np.vstack([P["C1"], P["C2"]])
    D = np.block([[P["D11"], P["D12"]],
                  [P["D21"], P.get("D22", np.zeros((P["C2"].shape[0], nu)))]])
    if k.dt is None:
        w, z, states = tuple(gp.w_names), tuple(gp.z_names), tuple(gp.state_names)
    else:
        w = tuple(f"w~[{i + 1}]" for i in range(P["B1"].shape[1]))
        z = tuple(f"z~[{i + 1}]" for i in range(P["C1"].shape[0]))
        states = tuple(f"x~[{i + 1}]" for i in range(A.shape[0]))
    return FrozenSystem(A, B, C, D, k.dt, w + k.outputs, z + k.inputs, states)


def frozen_closed_loop(gp: GeneralizedPlant, controller, rho) -> FrozenSystem:
    """`frozen_generalized_plant` closed with `frozen_controller` (lower LFT), w -> z: states
    [generalized plant's; controller's]. For a `--sampled` controller the lifted discrete-time
    loop at its step h (inputs and outputs the lifted w~, z~)."""
    k = frozen_controller(controller, rho)
    P = frozen_generalized_plant(gp, controller, rho)
    A, B, C, D = closed_loop(P, *k.matrices)
    if k.dt is not None:
        return FrozenSystem(A, B, C, D, k.dt, tuple(f"w~[{i + 1}]" for i in range(B.shape[1])),
                            tuple(f"z~[{i + 1}]" for i in range(C.shape[0])),
                            tuple(f"x~[{i + 1}]" for i in range(A.shape[0] - len(k.states)))
                            + k.states)
    return FrozenSystem(A, B, C, D, None, tuple(gp.w_names), tuple(gp.z_names),
                        tuple(gp.state_names) + k.states)
