"""Controller data for MATLAB users (LPVcore, LPVTools): a MATLAB 5 .mat file.

The file holds one struct, `controller`, with

* the decision data from which dK(rho) is exact (X, Y, Ahat, Chat affine in rho, Bhat, Dhat) and the
  generalized-plant matrices A, B2, C2 the reconstruction uses (see generator/realization.py);
  an affine matrix M(rho) = M0 + sum_i rho_i M_i is stored as a 3-D array M(:, :, 1 + i);
* dK(rho) = (Ak, Bk, Ck, Dk) and, for li2, the realized primal form K = (A, B, C, D) sampled on the
  verification grid, laid out for LPVTools' `pmat` (rows x cols x N1 x ... x Nm);
* gamma, the guarantee (its text, `guarantee_record` a struct of the record of
  synthesis/guarantee.py, `guarantee_record_json` the same as JSON), the scheduling names, maps
  (in the model-file grammar, which sympy
  also reads, and in MATLAB syntax) and ranges.

docs/toolchains.md documents every field. `load_incremental_controller` reads the file back into an
IncrementalController, so a test can check that the stored data reproduce the Python controller.
Reading runs no code from the file: the maps go through the model files' whitelisted parser
(`generator.model.expressions.parse_expression`), never through sympify.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import scipy.io
import sympy as sp

from .. import __version__
from ..designs import design_of
from ..errors import LpvFmuError
from ..files import atomic_output
from ..lpv.affine import Affine
from ..model.expressions import expression_to_text, parse_expression
from ..model.names import reserved_name_problem
from ..synthesis.guarantee import Guarantee
from ..synthesis.options import guarantee_for
from ..synthesis.realization import Decision, IncrementalController, RealizedController, realize

FORMAT_NAME = "lpvfmu-controller-mat"
FORMAT_VERSION = 1

def verification_points_per_axis(n_rho: int) -> int:
    """The verification grid's points per axis (generator.verify.verification_grid)."""
    return 41 if n_rho == 1 else 11

RECONSTRUCTION = (
    "Dk = Dhat; Bk (stored) = Bhat - Y(rho)*B2(rho)*Dk, constant in rho; "
    "Ck(rho) = (Chat(rho) - Dk*C2(rho)*X(rho)) / (I - Y(rho)*X(rho)); "
    "Ak(rho) = (Ahat(rho) - Bk*C2(rho)*X(rho) - Y(rho)*B2(rho)*Chat(rho) - Y(rho)*A(rho)*X(rho))"
    " / (I - Y(rho)*X(rho))"
)


def _affine_3d(M: Affine) -> np.ndarray:
    """M0, M1, ... stacked along the third axis (MATLAB: M(:,:,1) = M0, M(:,:,1+i) = M_i)."""
    return np.stack([np.asarray(T, dtype=float) for T in M.terms], axis=2)


def _affine_from_3d(array: np.ndarray) -> Affine:
    array = np.asarray(array, dtype=float)
    if array.ndim == 2:        # MATLAB drops a trailing singleton axis (no scheduling variable)
        array = array[:, :, None]
    return Affine(tuple(array[:, :, i].copy() for i in range(array.shape[2])))


def _cell(strings) -> np.ndarray:
    """A MATLAB cell array of char rows (a 1 x n cell, also for n = 1)."""
    cell = np.empty((1, len(strings)), dtype=object)
    for i, s in enumerate(strings):
        cell[0, i] = str(s)
    return cell


def grid_axes(controller: IncrementalController, points_per_axis: int | None = None):
    """Equidistant points on [lower_i, upper_i] for every scheduling variable (bounds included);
    by default those of the verification grid."""
    if points_per_axis is None:
        points_per_axis = verification_points_per_axis(controller.n_rho)
    if points_per_axis < 2:
        raise LpvFmuError(f"points per scheduling axis must be >= 2, got {points_per_axis}")
    return [np.linspace(lo, hi, points_per_axis)
            for lo, hi in zip(np.atleast_1d(controller.lower), np.atleast_1d(controller.upper))]


def _sample(fn, axes):
    """fn(rho) sampled on the tensor grid of `axes`: array (rows, cols, N1, ..., Nm)."""
    sizes = [len(a) for a in axes]
    out = None
    for index in np.ndindex(*sizes):
        rho = np.array([a[i] for a, i in zip(axes, index)])
        value = np.asarray(fn(rho), dtype=float)
        if out is None:
            out = np.zeros(value.shape + tuple(sizes))
        out[(slice(None), slice(None)) + index] = value
    if out is None:        # no scheduling variable: one sample
        out = np.asarray(fn(np.zeros(0)), dtype=float)
    return out


def controller_mat_struct(controller: IncrementalController, *, model: str,
                          realized: RealizedController | None = None,
                          axes=None, points_per_axis: int | None = None) -> dict:
    """The `controller` struct of the .mat file as a dict (nested dicts become MATLAB structs).

    `axes`: one 1-D array of rho values per scheduling variable; default `points_per_axis`
    equidistant points on each range (default: the verification grid's, 41 for one scheduling
    variable, 11 per axis for more).
    """
    realized = realized if realized is not None else realize(controller)
    if realized.incremental is not controller:
        raise LpvFmuError("the realized controller given to the .mat export is not built from the "
                          "incremental controller given with it")
    axes = grid_axes(controller, points_per_axis) if axes is None else [
        np.asarray(a, dtype=float).ravel() for a in axes]
    if len(axes) != controller.n_rho:
        raise LpvFmuError(f"the .mat export needs one grid axis per scheduling variable "
                          f"({controller.n_rho}), got {len(axes)}")
    d = controller.decision
    y_names = controller.input_names
    maps = [sp.sympify(m) for m in controller.scheduling_maps]
    sampled_dk = {
        name: _sample(lambda rho, k=k: controller.matrices(rho)[k], axes)
        for k, name in enumerate(("Ak", "Bk", "Ck", "Dk"))
    }
    struct = {
        "format": FORMAT_NAME,
        "format_version": float(FORMAT_VERSION),
        "generator_version": __version__,
        "model": model,
        "design": controller.design.name,
        "preset": controller.preset,
        "gamma": float(controller.gamma),
        "guarantee": controller.guarantee.text(),
        "guarantee_record": _guarantee_struct(controller.guarantee),
        "guarantee_record_json": json.dumps(controller.guarantee.to_json()),
        "order": float(controller.order),
        "inputs": _cell(y_names),                      # measured outputs y; controller input e = r - y
        "outputs": _cell(controller.output_names),     # control inputs u
        "scheduling": {
            "names": _cell(controller.scheduling_names),
            "maps": _cell([expression_to_text(m) for m in maps]),
            "maps_matlab": _cell([sp.octave_code(m) for m in maps]),
            "map_arguments": _cell(y_names),
            "lower": np.atleast_1d(np.asarray(controller.lower, dtype=float)).reshape(-1, 1),
            "upper": np.atleast_1d(np.asarray(controller.upper, dtype=float)).reshape(-1, 1),
        },
        "decision": {
            "X": _affine_3d(d.X), "Y": _affine_3d(d.Y),
            "Ahat": _affine_3d(d.Ahat), "Bhat": np.asarray(d.Bhat, dtype=float),
            "Chat": _affine_3d(d.Chat), "Dhat": np.asarray(d.Dhat, dtype=float),
        },
        "genplant": {"A": _affine_3d(controller.A), "B2": _affine_3d(controller.B2),
                     "C2": _affine_3d(controller.C2)},
        "Bk": np.asarray(controller.Bk, dtype=float),
        "Dk": np.asarray(controller.Dk, dtype=float),
        "reconstruction": RECONSTRUCTION,
        "grid": {
            "axes": _cell_of_arrays(axes),
            "layout": "rows x cols x N1 x ... x Nm (LPVTools pmat); axis i is rho_i",
            "dK": sampled_dk,
        },
        "realized": {
            "primal_form": bool(realized.primal_form),
            "n_states": float(realized.n_states),
            "state": ("[x~_k; x^_k] (paper's primal form K)" if realized.primal_form
                      else "x_k (dK itself)"),
        },
        "options_json": json.dumps(controller.options, default=str, sort_keys=True),
        "solver_json": json.dumps(controller.solver, default=str, sort_keys=True),
    }
    if controller.u_offset:     # the operating point's u*: the controller outputs u* + K's output
        struct["u_offset"] = np.asarray(controller.u_offset, dtype=float).reshape(-1, 1)
    if realized.primal_form:
        struct["grid"]["K"] = {
            name: _sample(lambda rho, k=k: realized.state_space(rho)[k], axes)
            for k, name in enumerate(("A", "B", "C", "D"))
        }
    return struct


def _cell_of_arrays(arrays) -> np.ndarray:
    cell = np.empty((1, len(arrays)), dtype=object)
    for i, a in enumerate(arrays):
        cell[0, i] = np.asarray(a, dtype=float).reshape(-1, 1)
    return cell


def write_controller_mat(path, controller: IncrementalController, *, model: str,
                         realized: RealizedController | None = None, axes=None,
                         points_per_axis: int | None = None) -> Path:
    """Write the .mat file atomically (temp file in the target folder, then os.replace)."""
    path = Path(path)
    struct = controller_mat_struct(controller, model=model, realized=realized, axes=axes,
                                   points_per_axis=points_per_axis)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise LpvFmuError(f"{path}: the target folder {folder} does not exist")
    with atomic_output(path) as tmp, open(tmp, "wb") as f:
        scipy.io.savemat(f, {"controller": struct}, long_field_names=True, do_compression=True,
                         oned_as="column")
    return path


def read_controller_mat(path) -> dict:
    """The `controller` struct as nested dicts (scipy.io.loadmat); numeric arrays keep their
    MATLAB shape (at least 2-D, no squeezing), char arrays become str, cells become lists."""
    path = Path(path)
    try:
        data = scipy.io.loadmat(path, squeeze_me=False, struct_as_record=False,
                                chars_as_strings=True)
    except (OSError, ValueError) as exc:
        raise LpvFmuError(f"{path}: not a readable .mat file ({exc})") from None
    struct = _from_matlab(data["controller"]) if "controller" in data else None
    if not isinstance(struct, dict) or struct.get("format") != FORMAT_NAME:
        raise LpvFmuError(f"{path}: no '{FORMAT_NAME}' struct named 'controller'")
    return struct


def _from_matlab(value):
    if isinstance(value, scipy.io.matlab.mat_struct):
        return {name: _from_matlab(getattr(value, name)) for name in value._fieldnames}
    if isinstance(value, np.ndarray):
        if value.dtype.kind == "U":
            return "".join(value.ravel().tolist())
        if value.dtype == object:
            items = [_from_matlab(v) for v in value.ravel(order="F")]
            if value.size == 1 and isinstance(items[0], dict):
                return items[0]                     # a 1 x 1 struct
            return items                            # a cell array
    return value


def _guarantee_struct(g: Guarantee) -> dict:
    """The guarantee record as a MATLAB struct (no empty values: NaN where a number is absent)."""
    nan = float("nan")
    s = g.sampled
    return {"kind": g.kind, "signal_class": g.signal_class, "rate_scope": g.rate_scope,
            "rate_bound": nan if g.rate_bound is None else float(g.rate_bound),
            "region": g.region, "time_domain": g.time_domain, "lmi_points": g.lmi_points,
            "sampled_data_h": nan if s is None else s.h,
            "sampled_data_norm": nan if s is None else s.norm,
            "advised_step": nan if s is None or s.advised_step is None else s.advised_step,
            "text": g.text()}


def _guarantee_of_struct(s: dict) -> Guarantee:
    if "guarantee_record_json" in s:
        return Guarantee.from_json(json.loads(str(s["guarantee_record_json"])))
    return guarantee_for(str(s["design"]), json.loads(s["options_json"]),
                        len(_strings(s["scheduling"]["names"])))


def _scalar(value) -> float:
    return float(np.asarray(value, dtype=float).ravel()[0])


def _strings(value) -> tuple[str, ...]:
    return (value,) if isinstance(value, str) else tuple(str(v) for v in value)


def load_incremental_controller(path) -> IncrementalController:
    """Rebuild the IncrementalController from a .mat file written by `write_controller_mat`.

    Raises LpvFmuError for a file that is not one (naming the file and, for a bad map, the
    field); no text of the file is ever evaluated."""
    s = read_controller_mat(path)
    try:
        return _controller_of_struct(s, str(path))
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
        raise LpvFmuError(f"{path}: not a controller .mat file of lpvfmu "
                          f"({type(exc).__name__}: {exc})") from None


def _controller_of_struct(s: dict, path: str) -> IncrementalController:
    dec, gp, sch = s["decision"], s["genplant"], s["scheduling"]
    y_names = _strings(sch["map_arguments"])
    for name in y_names:
        if reserved_name_problem(name):
            raise LpvFmuError(f"{path}: scheduling.map_arguments: {reserved_name_problem(name)}")
    # the maps read the measured outputs and (li2 scheduled on u) the controller's outputs
    symbols = {n: sp.Symbol(n, real=True) for n in (*y_names, *_strings(s["outputs"]))}
    maps = tuple(parse_expression(m, symbols, source=path, field=f"scheduling.maps[{i}]")
                 for i, m in enumerate(_strings(sch["maps"])))

    def mat2d(a):
        return np.atleast_2d(np.asarray(a, dtype=float))

    n_u, n_y = len(_strings(s["outputs"])), len(y_names)
    decision = Decision(
        X=_affine_from_3d(dec["X"]), Y=_affine_from_3d(dec["Y"]),
        Ahat=_affine_from_3d(dec["Ahat"]), Bhat=mat2d(dec["Bhat"]).reshape(-1, n_y),
        Chat=_affine_from_3d(dec["Chat"]), Dhat=mat2d(dec["Dhat"]).reshape(n_u, n_y))
    return IncrementalController(
        design=design_of(str(s["design"]), f"{path}: field 'design'"), preset=str(s["preset"]), gamma=_scalar(s["gamma"]),
        guarantee=_guarantee_of_struct(s), options=json.loads(s["options_json"]),
        scheduling_names=_strings(sch["names"]), scheduling_maps=maps,
        lower=np.atleast_1d(np.asarray(sch["lower"], dtype=float)),
        upper=np.atleast_1d(np.asarray(sch["upper"], dtype=float)),
        input_names=y_names, output_names=_strings(s["outputs"]), decision=decision,
        A=_affine_from_3d(gp["A"]), B2=_affine_from_3d(gp["B2"]), C2=_affine_from_3d(gp["C2"]),
        Bk=mat2d(s["Bk"]).reshape(-1, n_y), Dk=mat2d(s["Dk"]).reshape(n_u, n_y),
        solver=json.loads(s["solver_json"]),
        u_offset=(tuple(float(v) for v in np.asarray(s["u_offset"], dtype=float).ravel())
                  if "u_offset" in s else ()))
