"""`<model>_<design>_controller.json`: the synthesized controller, exact and self-contained.

Fields (format version 1):
  format, generator, model, source (the model file's name), model_sha256, controller_sha256
  (identities: Plant.sha256, IncrementalController.sha256), model_definition (the model as
  Plant.to_dict() without [experiment], whose sha256 is model_sha256), model_experiment (the
  model's [experiment], if it declares one: what `simulate` runs without signals), design,
  preset, gamma, guarantee (its text),
  guarantee_record (synthesis/guarantee.py: kind, signal_class, rate_scope, rate_bound, region,
  time_domain, lmi_points, sampled_data {h, norm, advice, ...}, text), options, solver,
  scheduling: {names, maps (expressions of the measured outputs), lower, upper},
  inputs (measured outputs y; the controller input is e = r - y), outputs (control inputs u),
  decision: {formula, X, Y, Ahat, Chat (affine: [M0, M1, ...] with M(rho) = M0 + sum rho_i M_i),
             Bhat, Dhat, A, B2, C2 (the generalized plant's, affine), Bk, Dk},
  realization: {form: 'primal' (li2: the paper's K with states [x~_k; x^_k]) or 'incremental'
                (l2: dK itself), formula},
  verification: the checks of verify.py and their numbers,
  samples: one per verification grid point: {rho, plant: {A, B1, B2, C1, C2, D11, D12, D21, D22},
            controller: {Ak, Bk, Ck, Dk}},
  actuator_limits (only if the model gives any): {<control input>: {min, max, rate_max,
            anti_windup, tracking_time}} (min/max absent: unbounded on that side).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .. import __version__
from ..designs import class_of, class_of_json, design_of
from ..errors import LpvFmuError
from ..files import atomic_output
from ..lpv.affine import Affine
from ..lpv.genplant import MATRIX_NAMES, GeneralizedPlant
from ..model.expressions import expression_to_text, parse_expression
from ..model.plant import ANTI_WINDUP, DEFAULT_TRACKING_TIME, ActuatorLimits, Plant
from ..synthesis.guarantee import Guarantee
from ..synthesis.options import guarantee_for
from ..synthesis.realization import Decision, IncrementalController, RealizedController, realize
from ..synthesis.verify import Verification, verification_grid

FORMAT_VERSION = 1
FORMULA = ("Dk = Dhat; Bk = Bhat - Y(rho) B2 Dk (constant); "
           "Ck(rho) = (Chat(rho) - Dk C2(rho) X(rho)) (I - Y(rho) X(rho))^-1; "
           "Ak(rho) = (Ahat(rho) - Bk C2(rho) X(rho) - Y(rho) B2(rho) Chat(rho) - Y(rho) A(rho) X(rho)) "
           "(I - Y(rho) X(rho))^-1")
PRIMAL_FORMULA = ("x~' = Ak x~ + Ak Bk e; x^' = Ck x~ + Ck Bk e; u = x^ + Dk e  "
                  "(state [x~_k; x^_k], e = r - y)")


INJECTION_FORMULA = ("x_k' = Ak x_k + Bv v; u = Ck x_k + Dv v; v = [r; y; G_1(c_1' y); ...] "
                     "(li2x: dK(rho) = (Ak, [Br, By(rho)], Ck, [Dr, Dy(rho)]) on [dr; dy] is its "
                     "Gateaux derivative; By(rho) = By0 + sum_l rho_l b_l c_l')")


def injection_to_json(inc, plant: Plant, gp: GeneralizedPlant, verification) -> dict:
    """The li2x controller (synthesis/injection.py): constant Ak, Ck, the reference gains, the
    scheduled gains on y, the channels (c_l, G_l) and the Lyapunov matrices of the synthesis."""
    from ..synthesis.injection import measurement
    Cm, D21m = measurement(gp)
    samples = []
    for rho in verification_grid(gp):
        # the generalized plant with the controller's measurement [r; y] (C2, D21 replaced), so
        # that the lower LFT of plant and controller is the closed loop as for every design
        P = dict(gp.at(rho), C2=Cm, D21=D21m, D22=np.zeros((Cm.shape[0], gp.B2.shape[1])))
        Ak, Bk, Ck, Dk = inc.matrices(rho)
        samples.append({"rho": rho.tolist(),
                        "plant": {n: P[n].tolist() for n in MATRIX_NAMES},
                        "controller": {"Ak": Ak.tolist(), "Bk": Bk.tolist(), "Ck": Ck.tolist(),
                                       "Dk": Dk.tolist()}})
    s = inc.synthesis
    return {
        "format": FORMAT_VERSION, "generator": f"lpvfmu {__version__}", "model": plant.name,
        "source": plant.source, "design": inc.design.name, "preset": inc.preset, "gamma": inc.gamma,
        "guarantee": inc.guarantee.text(), "guarantee_record": inc.guarantee.to_json(),
        "options": inc.options, "solver": inc.solver,
        "scheduling": {"names": list(inc.scheduling_names),
                       "maps": [expression_to_text(m) for m in inc.scheduling_maps],
                       "lower": inc.lower.tolist(), "upper": inc.upper.tolist()},
        "inputs": list(inc.input_names), "outputs": list(inc.output_names),
        "injection": {"Ak": inc.Ak.tolist(), "Ck": inc.Ck.tolist(), "Br": inc.Br.tolist(),
                      "Dr": inc.Dr.tolist(), "By": inc.By.to_json(), "Dy": inc.Dy.to_json(),
                      "channels": [{"name": c.name, "direction": c.direction.tolist(),
                                    "antiderivative": expression_to_text(c.antiderivative)}
                                   for c in inc.channels],
                      "X": s.X.tolist(), "Y": s.Y.tolist(), "gamma_history": list(s.history),
                      "gamma_lpv_start": s.gamma_lpv},
        # the Lyapunov matrices in the layout of the other designs (constant: one term each), for
        # the readers of every controller JSON (the report's conditioning of I - Y X)
        "decision": {"formula": "li2x: X, Y constant; the controller is in 'injection'",
                     "X": [s.X.tolist()], "Y": [s.Y.tolist()]},
        "realization": {"form": "injection", "formula": INJECTION_FORMULA},
        "verification": verification.to_json() if verification else None,
        "samples": samples,
        **auto_scheduling_json(gp),
    }


def injection_from_json(data: dict, source: str):
    """A li2x controller from its JSON (`injection_to_json`)."""
    from ..synthesis.injection import (
        Channel,
        InjectionController,
        InjectionSynthesis,
        RealizedInjection,
    )
    sch, j = data["scheduling"], data["injection"]
    allowed = {name: Plant.symbol(name) for name in data["inputs"]}
    maps = tuple(parse_expression(m, allowed, source=source, field=f"scheduling.maps[{i}]")
                 for i, m in enumerate(sch["maps"]))
    n, nu, ny = len(j["Ak"]), len(data["outputs"]), len(data["inputs"])
    channels = tuple(Channel(c["name"], np.array(c["direction"], float),
                             parse_expression(c["antiderivative"], allowed, source=source,
                                              field=f"injection.channels[{i}].antiderivative"))
                     for i, c in enumerate(j["channels"]))
    synthesis = InjectionSynthesis(gamma=float(data["gamma"]), gamma_lpv=float(j["gamma_lpv_start"]),
                                   history=tuple(j["gamma_history"]), iterations=len(j["gamma_history"]),
                                   solve_time=0.0, X=_mat(j["X"]), Y=_mat(j["Y"]), status="from JSON")
    inc = InjectionController(
        design=design_of(data["design"], f"{source}: field 'design'"), preset=data["preset"],
        gamma=float(data["gamma"]), guarantee=guarantee_from_json(data), options=data["options"],
        scheduling_names=tuple(sch["names"]),
        scheduling_maps=maps, lower=np.array(sch["lower"], float), upper=np.array(sch["upper"], float),
        input_names=tuple(data["inputs"]), output_names=tuple(data["outputs"]),
        Ak=_mat(j["Ak"]).reshape(n, n), Ck=_mat(j["Ck"]).reshape(nu, n),
        Br=_mat(j["Br"]).reshape(n, ny), Dr=_mat(j["Dr"]).reshape(nu, ny),
        By=_affine(j["By"], (n, ny)), Dy=_affine(j["Dy"], (nu, ny)), channels=channels,
        synthesis=synthesis, solver=data.get("solver", {}))
    arrays = [inc.Ak, inc.Ck, inc.Br, inc.Dr, *inc.By.terms, *inc.Dy.terms, inc.lower, inc.upper]
    if not all(np.all(np.isfinite(a)) for a in arrays) or not np.isfinite(inc.gamma):
        raise LpvFmuError(f"{source}: field 'injection': not finite (NaN or infinity)")
    if inc.lower.shape != inc.upper.shape or not np.all(inc.lower < inc.upper):
        raise LpvFmuError(f"{source}: field 'scheduling': every range needs lower < upper")
    return inc, RealizedInjection(inc)


SAMPLED_FORMULA = {
    True: ("velocity form on the difference operator, state [v; u_prev; e_prev]: de = e - e_prev; "
           "u = u_prev + Ck(rho) v + Dk(rho) de; v <- v + h (Ak(rho) v + Bk(rho) de); "
           "u_prev <- u; e_prev <- e (so du = dK_rho(de) exactly, any rho_n sequence)"),
    False: "x_k <- x_k + h (Ak(rho) x_k + Bk(rho) e); u = Ck(rho) x_k + Dk(rho) e",
}


def sampled_to_json(inc, plant: Plant, gp: GeneralizedPlant, verification) -> dict:
    """A `--sampled` controller (synthesis/sampled.py): the delta-form matrices as Chebyshev
    coefficients over P, the decision data X, Y and the transformed variables' coefficients."""
    from ..synthesis.sampled import lifted_plant_at, uniform_grid
    fit, dec = inc.fit, inc.decision
    samples = []
    for rho in uniform_grid(inc.lower, inc.upper, 11):
        P = lifted_plant_at(gp, rho, inc.step_size)
        Ak, Bk, Ck, Dk = inc.shift_matrices(rho)
        samples.append({"rho": rho.tolist(), "lifted_plant": {n: P[n].tolist() for n in P},
                        "controller_shift_form": {"Ak": Ak.tolist(), "Bk": Bk.tolist(),
                                                  "Ck": Ck.tolist(), "Dk": Dk.tolist()}})
    return {
        "format": FORMAT_VERSION, "generator": f"lpvfmu {__version__}", "model": plant.name,
        "source": plant.source_name, "model_sha256": plant.sha256,
        "controller_sha256": inc.sha256,
        "model_definition": {k: v for k, v in plant.to_dict().items() if k != "experiment"},
        **({"model_experiment": plant.experiment.to_dict()} if plant.experiment is not None else {}),
        "design": inc.design.name, "preset": inc.preset, "gamma": inc.gamma,
        "guarantee": inc.guarantee.text(), "guarantee_record": inc.guarantee.to_json(),
        "options": inc.options, "solver": inc.solver, "sampled": True,
        "step_size": inc.step_size,
        "scheduling": {"names": list(inc.scheduling_names),
                       "maps": [expression_to_text(m) for m in inc.scheduling_maps],
                       "lower": inc.lower.tolist(), "upper": inc.upper.tolist()},
        "inputs": list(inc.input_names), "outputs": list(inc.output_names),
        "chebyshev": {"degree": fit.degree, "basis": "prod_i T_{k_i}(t_i), t = 2 (rho - lower) "
                      "/ (upper - lower) - 1, k in range(degree + 1)^n_rho (row-major)",
                      **{name: fit.coefficients[name].tolist() for name in ("Ak", "Bk", "Ck", "Dk")}},
        "decision": {"X": dec.X.tolist(), "Y": dec.Y.tolist(),
                     "degree": dec.variables.degree,
                     **{name: C.tolist() for name, C in dec.variables.coefficients.items()}},
        "realization": {"form": "sampled_velocity" if inc.velocity else "sampled",
                        "formula": SAMPLED_FORMULA[inc.velocity]},
        "verification": verification.to_json() if verification else None,
        "samples": samples,
    }


def sampled_from_json(data: dict, source: str):
    """A `--sampled` controller from its JSON (`sampled_to_json`)."""
    from ..synthesis.sampled import (
        ChebyshevFit,
        RealizedSampled,
        SampledController,
        SampledDecision,
        SampledSynthesis,
    )
    sch, cheb, dec = data["scheduling"], data["chebyshev"], data["decision"]
    allowed = {name: Plant.symbol(name) for name in data["inputs"]}
    maps = tuple(parse_expression(m, allowed, source=source, field=f"scheduling.maps[{i}]")
                 for i, m in enumerate(sch["maps"]))
    lower, upper = np.array(sch["lower"], float), np.array(sch["upper"], float)
    fit = ChebyshevFit(lower, upper, int(cheb["degree"]),
                       {k: np.array(cheb[k], float) for k in ("Ak", "Bk", "Ck", "Dk")})
    variables = ChebyshevFit(lower, upper, int(dec["degree"]),
                             {k: np.array(dec[k], float) for k in ("Ahat", "Bhat", "Chat", "Dhat")})
    solver = data.get("solver", {})
    info = SampledSynthesis(gamma=float(data["gamma"]), status=str(solver.get("status", "")),
                            iterations=int(solver.get("iterations", 0)),
                            solve_time=float(solver.get("solve_time", 0.0)),
                            setup_time=float(solver.get("setup_time", 0.0)),
                            grid=int(solver.get("lmi_points", 0)),
                            variable_degree=int(dec["degree"]), fit_degree=int(cheb["degree"]),
                            fit_error=float(solver.get("fit_error", math.nan)),
                            fit_points=int(solver.get("fit_points", 0)))
    form = data["realization"]["form"]
    inc = SampledController(
        design=design_of(data["design"], f"{source}: field 'design'"), preset=data["preset"],
        gamma=float(data["gamma"]), guarantee=guarantee_from_json(data), options=data["options"],
        scheduling_names=tuple(sch["names"]), scheduling_maps=maps, lower=lower, upper=upper,
        input_names=tuple(data["inputs"]), output_names=tuple(data["outputs"]),
        step_size=float(data["step_size"]), fit=fit,
        decision=SampledDecision(np.array(dec["X"], float), np.array(dec["Y"], float), variables),
        velocity=form == "sampled_velocity", synthesis=info, solver=solver)
    arrays = [*fit.coefficients.values(), *variables.coefficients.values(), inc.decision.X,
              inc.decision.Y, lower, upper, np.array([inc.gamma, inc.step_size])]
    if not all(np.all(np.isfinite(a)) for a in arrays):
        raise LpvFmuError(f"{source}: field 'chebyshev': not finite (NaN or infinity)")
    if lower.shape != upper.shape or not np.all(lower < upper) or not inc.step_size > 0:
        raise LpvFmuError(f"{source}: field 'scheduling': every range needs lower < upper")
    return inc, RealizedSampled(inc)


def controller_to_json(inc: IncrementalController, plant: Plant, gp: GeneralizedPlant,
                       verification: Verification | None) -> dict:
    """The controller JSON of `inc`, as its class writes it."""
    return class_of(inc).to_json(inc, plant, gp, verification)


def lpv_to_json(inc: IncrementalController, plant: Plant, gp: GeneralizedPlant,
                verification: Verification | None) -> dict:
    """The JSON of an l2/li2 controller (the module docstring's fields)."""
    d = inc.decision
    primal = inc.design.primal_realization
    samples = []
    for rho in verification_grid(gp):
        P = gp.at(rho)
        Ak, Bk, Ck, Dk = inc.matrices(rho)
        samples.append({"rho": rho.tolist(),
                        "plant": {n: P[n].tolist() for n in MATRIX_NAMES},
                        "controller": {"Ak": Ak.tolist(), "Bk": Bk.tolist(), "Ck": Ck.tolist(),
                                       "Dk": Dk.tolist()}})
    return {
        "format": FORMAT_VERSION,
        "generator": f"lpvfmu {__version__}",
        "model": plant.name,
        "source": plant.source_name,         # the file's name only: no folder of the build machine
        "model_sha256": plant.sha256,         # the model's and the controller's identity, as in
        "controller_sha256": inc.sha256,      # the FMUs' modelDescription (sim/closed_loop.py)
        # the model itself (Plant.to_dict without [experiment]): simulate rebuilds it from here
        "model_definition": {k: v for k, v in plant.to_dict().items() if k != "experiment"},
        # and its experiment, which simulate runs when given no signals (not in the identity)
        **({"model_experiment": plant.experiment.to_dict()} if plant.experiment is not None else {}),
        "design": inc.design.name,
        "preset": inc.preset,
        "gamma": inc.gamma,
        "guarantee": inc.guarantee.text(),
        "guarantee_record": inc.guarantee.to_json(),
        "options": inc.options,
        "solver": inc.solver,
        "scheduling": {"names": list(inc.scheduling_names),
                       "maps": [expression_to_text(m) for m in inc.scheduling_maps],
                       "lower": inc.lower.tolist(), "upper": inc.upper.tolist()},
        "inputs": list(inc.input_names),
        "outputs": list(inc.output_names),
        "decision": {"formula": FORMULA, "X": d.X.to_json(), "Y": d.Y.to_json(),
                     "Ahat": d.Ahat.to_json(), "Chat": d.Chat.to_json(), "Bhat": d.Bhat.tolist(),
                     "Dhat": d.Dhat.tolist(), "A": inc.A.to_json(), "B2": inc.B2.to_json(),
                     "C2": inc.C2.to_json(), "Bk": inc.Bk.tolist(), "Dk": inc.Dk.tolist()},
        **({"u_offset": list(inc.u_offset)} if inc.u_offset else {}),
        "realization": {"form": "primal" if primal else "incremental",
                        "formula": PRIMAL_FORMULA if primal else "dK(rho) as is"},
        "verification": verification.to_json() if verification else None,
        "samples": samples,
        **({"actuator_limits": {name: lim.resolved(inc.design).to_dict()
                                for name, lim in plant.input_limits.items()}}
           if plant.input_limits else {}),
        **auto_scheduling_json(gp),
    }


def auto_scheduling_json(gp: GeneralizedPlant) -> dict:
    """`auto_scheduling` (the variables, P, the region and the embedding check) for a design
    whose scheduling the tool chose (`scheduling = "auto"`); nothing otherwise."""
    auto = getattr(gp.lpv, "auto", None)
    return {"auto_scheduling": auto.to_dict()} if auto is not None else {}


def actuator_limits_from_json(data: dict, source: str = "<json>") -> dict[str, ActuatorLimits]:
    """The `actuator_limits` of a controller JSON (empty: none), checked as the model's are."""
    out = {}
    for name, entry in (data.get("actuator_limits") or {}).items():
        try:
            lim = ActuatorLimits(min=float(entry.get("min", -math.inf)), max=float(entry.get("max", math.inf)),
                                 rate_max=None if entry.get("rate_max") is None else float(entry["rate_max"]),
                                 anti_windup=str(entry.get("anti_windup", "clamp")),
                                 tracking_time=float(entry.get("tracking_time", DEFAULT_TRACKING_TIME)))
        except (TypeError, ValueError, AttributeError) as exc:
            raise LpvFmuError(f"{source}: field 'actuator_limits.{name}': {exc}") from None
        if (name not in data.get("outputs", ()) or not lim.min < lim.max or math.isnan(lim.min)
                or lim.anti_windup not in ANTI_WINDUP or not lim.tracking_time > 0
                or (lim.rate_max is not None and not (math.isfinite(lim.rate_max) and lim.rate_max > 0))):
            raise LpvFmuError(f"{source}: field 'actuator_limits.{name}': not a valid actuator limit")
        out[name] = lim
    return out


def guarantee_from_json(data: dict) -> Guarantee:
    """The structured record (`guarantee_record`); a file without one (written before the record
    existed) gets the record its design and options imply."""
    if data.get("guarantee_record") is not None:
        return Guarantee.from_json(data["guarantee_record"])
    return guarantee_for(data["design"], data["options"], len(data["scheduling"]["names"]))


def write_json_atomic(path: Path, data: dict) -> Path:
    with atomic_output(path) as tmp, open(tmp, "w") as fh:
        json.dump(data, fh, indent=1)
    return path


def write_controller_json(path: Path, inc: IncrementalController, plant: Plant,
                          gp: GeneralizedPlant, verification: Verification | None) -> Path:
    """Write `<model>_<design>_controller.json` (the format above) atomically; returns `path`."""
    return write_json_atomic(path, controller_to_json(inc, plant, gp, verification))


def _mat(x, rows: int | None = None) -> np.ndarray:
    a = np.array(x, dtype=float)
    return a.reshape(rows if rows is not None else len(x), -1) if a.ndim < 2 else a


def _affine(data, shape) -> Affine:
    return Affine(tuple(np.array(T, dtype=float).reshape(shape) for T in data))


def controller_from_json(data: dict, source: str = "<json>") -> tuple[IncrementalController, RealizedController]:
    """Rebuild dK(rho) (and the realized controller) exactly from the JSON's decision data, by
    the JSON's class."""
    try:
        if data.get("format") != FORMAT_VERSION:
            raise LpvFmuError(f"{source}: unsupported controller JSON format {data.get('format')!r}")
        return class_of_json(data).from_json(data, source)
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
        raise LpvFmuError(f"{source}: not a controller JSON of lpvfmu ({type(exc).__name__}: {exc})") from None


def lpv_from_json(data: dict, source: str = "<json>") -> tuple[IncrementalController, RealizedController]:
    """An l2/li2 controller from its JSON (`lpv_to_json`)."""
    try:
        dec, sch = data["decision"], data["scheduling"]
        n = len(dec["X"][0])
        nu, ny = len(data["outputs"]), len(data["inputs"])
        # the maps read the measured outputs and (li2 scheduled on u) the controller's outputs
        allowed = {name: Plant.symbol(name) for name in (*data["inputs"], *data["outputs"])}
        maps = tuple(parse_expression(m, allowed, source=source, field=f"scheduling.maps[{i}]")
                     for i, m in enumerate(sch["maps"]))
        decision = Decision(X=_affine(dec["X"], (n, n)), Y=_affine(dec["Y"], (n, n)),
                            Ahat=_affine(dec["Ahat"], (n, n)), Bhat=_mat(dec["Bhat"]).reshape(n, ny),
                            Chat=_affine(dec["Chat"], (nu, n)), Dhat=np.array(dec["Dhat"]).reshape(nu, ny))
        inc = IncrementalController(
            design=design_of(data["design"], f"{source}: field 'design'"), preset=data["preset"], gamma=float(data["gamma"]),
            guarantee=guarantee_from_json(data), options=data["options"],
            scheduling_names=tuple(sch["names"]), scheduling_maps=maps,
            lower=np.array(sch["lower"], float), upper=np.array(sch["upper"], float),
            input_names=tuple(data["inputs"]), output_names=tuple(data["outputs"]),
            decision=decision, A=_affine(dec["A"], (n, n)), B2=_affine(dec["B2"], (n, nu)),
            C2=_affine(dec["C2"], (ny, n)), Bk=np.array(dec["Bk"], float).reshape(n, ny),
            Dk=np.array(dec["Dk"], float).reshape(nu, ny), solver=data.get("solver", {}),
            u_offset=tuple(float(v) for v in data.get("u_offset", ())))
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
        raise LpvFmuError(f"{source}: not a controller JSON of lpvfmu ({type(exc).__name__}: {exc})") from None
    _check_finite(inc, source)
    return inc, realize(inc)


def _check_finite(inc: IncrementalController, source: str) -> None:
    """Every number of the controller finite, every range non-empty (a JSON file may hold NaN)."""
    d = inc.decision
    arrays = {"decision.X": d.X.terms, "decision.Y": d.Y.terms, "decision.Ahat": d.Ahat.terms,
              "decision.Chat": d.Chat.terms, "decision.Bhat": [d.Bhat], "decision.Dhat": [d.Dhat],
              "decision.A": inc.A.terms, "decision.B2": inc.B2.terms, "decision.C2": inc.C2.terms,
              "decision.Bk": [inc.Bk], "decision.Dk": [inc.Dk], "scheduling.lower": [inc.lower],
              "scheduling.upper": [inc.upper], "gamma": [np.array([inc.gamma])]}
    for field, terms in arrays.items():
        if not all(np.all(np.isfinite(np.asarray(t, dtype=float))) for t in terms):
            raise LpvFmuError(f"{source}: field '{field}': not finite (NaN or infinity)")
    if inc.lower.shape != inc.upper.shape or not np.all(inc.lower < inc.upper):
        raise LpvFmuError(f"{source}: field 'scheduling': every range needs lower < upper")


def load_controller_json(path) -> tuple[IncrementalController, RealizedController]:
    """Read `<model>_<design>_controller.json` (written by `generate` / `synthesize`).

    Parameters
    ----------
    path : path
        The JSON file.

    Returns
    -------
    (IncrementalController, RealizedController)
        dK(rho) rebuilt exactly from the decision data, and the controller that runs.
        Raises LpvFmuError naming the file for anything that is not such a JSON.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
        if not isinstance(data, dict):
            raise LpvFmuError(f"{path}: not a controller JSON of lpvfmu (expected an object)")
    except OSError as exc:
        raise LpvFmuError(f"{path}: cannot read ({exc.strerror})") from None
    except json.JSONDecodeError as exc:
        raise LpvFmuError(f"{path}:{exc.lineno}: invalid JSON ({exc.msg})") from None
    except UnicodeDecodeError as exc:
        raise LpvFmuError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    return controller_from_json(data, source=str(path))
