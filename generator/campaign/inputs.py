"""The campaign's inputs: the model, the FMUs and the controller JSON generated from it, checked
against each other, and the `RunConfig` the workers get.

Refused as a mismatch (one line naming the file and what differs): FMUs or JSON of another
model or design; a controller JSON whose generalized plant (plant, weights, W3) differs from the
model's (the model file changed since `generate`); a plant FMU whose parameter start values
differ from the model's; a controller FMU whose gamma (in its description) is not the JSON's.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np
import sympy as sp

from ..designs import Design, class_of, class_of_json, design_of
from ..errors import CampaignError, CampaignOptionError
from ..interop.controller_json import load_controller_json
from ..lpv.embedding import resolve_design
from ..lpv.genplant import MATRIX_NAMES, generalized_plant, realize_weight
from ..model import Plant, builtin_model, load_model
from ..model.plant import DesignSpec
from ..sim.closed_loop import check_controller_record, closed_loop_connections
from ..sim.fmi import inspect_fmu
from ..sim.options import RunOptions
from ..synthesis.guarantee import Guarantee, rate_scope_of
from ..synthesis.lifting import sampled_data_norm
from .norms import PerformanceNorms
from .options import MAX_RUN_STEPS
from .signals import SignalClass
from .tasks import RunConfig, fmu_digest

#: relative tolerance of the generalized-plant comparison (the JSON stores full precision)
MATRIX_RTOL = 1e-9
#: default disturbance bound: 5 |W3| (offset and step levels reach 4 |W3|, d_i = 4)
DISTURBANCE_W3_MULTIPLE = 5.0
#: default reference bound: this share of the largest |y_i| keeping the scheduling map in P
REFERENCE_SHARE_OF_RANGE = 0.5


@dataclass(frozen=True, eq=False)
class CampaignInputs:
    """What the client knows about the campaign (the workers get `config` and `files`)."""

    plant: Plant
    design: Design
    gamma: float
    guarantee: str
    preset: str
    options: Mapping
    scheduling_names: tuple[str, ...]
    plant_fmu: Path
    controller_fmu: Path
    controller_json: Path
    config: RunConfig
    files: Mapping[str, tuple[str, bytes]]     # sha -> (file name, bytes) for the workers
    frozen: Mapping                            # frozen-rho closed loops: see `frozen_peaks`
    record: Guarantee | None = None            # the controller's guarantee record
    sampled: Mapping | None = None             # the sampled-data norm at the campaign's step
    #: the controller's class bounds the held ratios at its own step by gamma (its
    #: `campaign_bounds`): the campaign judges and searches the held ratio against gamma
    gamma_bounds_held_ratio: bool = False

    @property
    def guarantee_kinds(self) -> tuple[str, ...]:
        """Which ratios the controller's gamma bounds, from its guarantee record: an L2 gain the
        gain; a velocity gain the velocity ratio (time-shift pairs); an incremental gain the
        incremental ratio and the gain (w_b = 0 from rest gives z_b = 0)."""
        kind = self.record.kind if self.record is not None else self.design.guarantee_kind
        return {"l2_gain": ("gain",), "velocity_gain": ("velocity",),
                "incremental_gain": ("incremental", "gain")}[kind]

    @property
    def rate_scope(self) -> tuple[str, float | None]:
        """('any', None): quadratic stability, any rate of rho; ('bounded', nu): |rho'| <= nu;
        ('frozen', None): the LMIs dropped the rate term (frozen rho only)."""
        return rate_scope_of(self.options)


def load_inputs(*, model: str | Path | None, fmus_dir: str | Path, design: str | Design,
                stop_time: float, step_size: float, reference_max=None,
                disturbance_max=None) -> CampaignInputs:
    """Read and cross-check everything; nothing is written."""
    _check_run_size(stop_time, step_size)
    run = RunOptions(stop_time=stop_time, step_size=step_size)     # the one rule of a run
    stop_time, step_size = run.stop_time, run.step_size
    if not isinstance(design, Design):
        design = design_of(design, "design")
    plant = builtin_model() if model is None else load_model(model)
    design, declaration = resolve_design(plant, design)
    folder = Path(fmus_dir)
    if not folder.is_dir():
        raise CampaignOptionError("fmus_dir", f"'{folder}' is not a folder (generate the FMUs "
                                              f"with `lpvfmu generate --out {folder}`)")
    plant_fmu = folder / f"{plant.name}_plant.fmu"
    ctrl_fmu = folder / f"{plant.name}_{design.name}_controller.fmu"
    ctrl_json = ctrl_fmu.with_suffix(".json")
    for path in (plant_fmu, ctrl_fmu, ctrl_json):
        if not path.is_file():
            found = sorted(p.name for p in folder.glob("*_controller.json"))
            raise CampaignOptionError(
                "fmus_dir", f"no {path.name} in '{folder}' for model '{plant.name}', design "
                f"'{design}' (controller JSONs there: {', '.join(found) or 'none'})")
    raw = _read_json(ctrl_json)
    if raw.get("model") != plant.name:
        raise CampaignError(f"{ctrl_json}: the controller was generated for model "
                            f"'{raw.get('model')}', not '{plant.name}' ({plant.source})")
    if raw.get("design") != design.name:
        raise CampaignError(f"{ctrl_json}: design '{raw.get('design')}', not '{design}'")
    if raw.get("model_sha256") and raw["model_sha256"] != plant.sha256:
        raise CampaignError(f"{ctrl_json}: synthesized for another '{plant.name}' model (sha256 "
                            f"{str(raw['model_sha256'])[:12]}; {plant.source} has "
                            f"{plant.sha256[:12]}): regenerate the FMUs")
    inc, _ = load_controller_json(ctrl_json)
    h = class_of(inc).step_size(inc)
    if h is not None and abs(float(step_size) - h) > 1e-9 * h:
        raise CampaignOptionError("step_size", f"{step_size:g}: the {design} controller in "
                                  f"{ctrl_json.name} was synthesized for the sampled-data loop at "
                                  f"h = {h:g} s and runs at that step only")
    _check_generalized_plant(plant, design, declaration, raw, ctrl_json)
    plant_comp = inspect_fmu(plant_fmu, "plant")
    ctrl_comp = inspect_fmu(ctrl_fmu, "controller")
    _check_plant_fmu(plant, plant_comp, plant_fmu)
    _check_controller_fmu(plant, design, inc.gamma, ctrl_comp, ctrl_fmu, ctrl_json)
    check_controller_record(ctrl_comp, raw, ctrl_json)

    conns, refs, dists = closed_loop_connections(plant_fmu, ctrl_fmu)
    # the outputs of z's W1 rows: the tracked ones (a measured-only output has no W1, no r)
    tracked = {o.name for o in plant.tracked_outputs}
    outputs = tuple(f"plant.{n}" for n in inc.input_names if n in tracked)
    controls = tuple(f"controller.{n}" for n in inc.output_names)
    scheduling = tuple(f"controller.{n}" for n in inc.scheduling_names)
    sources = {s for s, _ in conns}
    for key in outputs + controls:
        if key not in sources:
            raise CampaignError(f"{ctrl_fmu}: '{key}' is not connected in the closed loop")
    for n in inc.scheduling_names:
        if n not in ctrl_comp.variables or ctrl_comp.variables[n].causality != "output":
            raise CampaignError(f"{ctrl_fmu}: no scheduling output '{n}'")
    if len(refs) != len(plant.tracked_outputs):
        raise CampaignError(f"{ctrl_fmu}: {len(refs)} reference inputs for "
                            f"{len(plant.tracked_outputs)} tracked outputs")

    dmap, d_bounds = _disturbance_map(plant, dists, disturbance_max)
    r_bounds = _reference_bounds(plant, declaration, inc.lower, inc.upper, reference_max)
    signals = SignalClass(stop_time=float(stop_time), step_size=float(step_size),
                          reference_names=tuple(refs), reference_max=r_bounds,
                          disturbance_names=tuple(dists), disturbance_max=d_bounds)
    norms = PerformanceNorms.of([realize_weight(tf) for tf in plant.wiring.W1],
                                [realize_weight(tf) for tf in plant.wiring.W2], dmap, step_size)
    plant_bytes, ctrl_bytes = plant_fmu.read_bytes(), ctrl_fmu.read_bytes()
    plant_sha, ctrl_sha = fmu_digest(plant_bytes), fmu_digest(ctrl_bytes)
    files = {plant_sha: (plant_fmu.name, plant_bytes), ctrl_sha: (ctrl_fmu.name, ctrl_bytes)}
    config = RunConfig(plant_fmu=plant_sha, controller_fmu=ctrl_sha, connections=tuple(conns),
                       reference_inputs=tuple(f"controller.{n}" for n in refs),
                       disturbance_inputs=tuple(f"plant.{n}" for n in dists),
                       outputs=outputs, controls=controls, scheduling=scheduling,
                       rho_lower=tuple(map(float, inc.lower)),
                       rho_upper=tuple(map(float, inc.upper)), signals=signals, norms=norms,
                       parameters=dict(plant.parameters),
                       unsaturated=tuple(f"controller.{n}_unsat" for n in inc.output_names
                                         if f"{n}_unsat" in ctrl_comp.variables))
    # a class whose gamma bounds the held ratios at its own step gives its own figures
    own = class_of(inc).campaign_bounds(inc, raw)
    frozen, sampled = own if own is not None else (frozen_peaks(raw, len(refs)),
                                                   sampled_norm(raw, step_size))
    return CampaignInputs(plant=plant, design=design, gamma=float(inc.gamma),
                          guarantee=inc.guarantee.text(), preset=inc.preset, options=dict(inc.options),
                          scheduling_names=tuple(inc.scheduling_names), plant_fmu=plant_fmu,
                          controller_fmu=ctrl_fmu, controller_json=ctrl_json, config=config,
                          files=files, record=inc.guarantee,
                          frozen=frozen, sampled=sampled, gamma_bounds_held_ratio=own is not None)


def sampled_data_norm_samples(raw: dict, step_size: float) -> list[tuple[list, float]]:
    """(rho, sampled-data norm at `step_size`) at the JSON's verification points (lifting.py)."""
    out = []
    for s in raw.get("samples") or []:
        c = s["controller"]
        K = tuple(np.atleast_2d(np.array(c[k], float)) for k in ("Ak", "Bk", "Ck", "Dk"))
        P = {k: np.atleast_2d(np.array(v, float)) for k, v in s["plant"].items()}
        out.append((list(s["rho"]), sampled_data_norm(P, K, step_size)))
    return out


def sampled_norm(raw: dict, step_size: float) -> dict | None:
    """The bound of the held ratios at frozen rho: the largest sampled-data norm over P and
    the one at each verification point."""
    points = sampled_data_norm_samples(raw, step_size)
    if not points:
        return None
    rho, norm = max(points, key=lambda p: p[1])
    return {"h": float(step_size), "max": float(norm), "at_rho": rho,
            "points": [{"rho": r, "norm": float(n)} for r, n in points]}


def frozen_peaks(raw: dict, n_ref: int) -> dict:
    """sigma_max of the frozen closed loops w -> z at the JSON's verification points: the peak
    over all frequencies (1e-4..1e4 rad/s) and the peak of r -> z within the signal class's
    chirp frequencies, with its frequency (where a sine makes the ratio largest)."""
    from .signals import FREQ_LIMITS

    wide = np.geomspace(1e-4, 1e4, 401)
    chirp = 2 * np.pi * np.geomspace(*FREQ_LIMITS, 201)
    points = []
    for sample in raw.get("samples") or []:
        P = {k: np.atleast_2d(np.asarray(v, float)) for k, v in sample["plant"].items()}
        K = {k: np.atleast_2d(np.asarray(v, float)) for k, v in sample["controller"].items()}
        A, B, C, D = _lower_lft(P, K)
        s_wide = _sigma(A, B, C, D, wide)
        s_r = _sigma(A, B[:, :n_ref], C, D[:, :n_ref], chirp)
        i = int(np.argmax(s_r))
        points.append({"rho": sample["rho"], "stable": bool(np.all(np.linalg.eigvals(A).real < 0)),
                       "peak": float(np.max(s_wide)), "peak_rad_s": float(wide[np.argmax(s_wide)]),
                       "peak_r_in_class": float(s_r[i]),
                       "peak_r_hz": float(chirp[i] / (2 * np.pi))})
    top = max(points, key=lambda p: p["peak"]) if points else None
    return {"points": points, "max_peak": top["peak"] if top else None,
            "max_peak_rho": top["rho"] if top else None,
            "max_peak_rad_s": top["peak_rad_s"] if top else None}


def _lower_lft(P, K):
    """The frozen closed loop of the generalized plant (D22 = 0) and dK."""
    A, B1, B2, C1, C2, D11, D12, D21 = (P[k] for k in ("A", "B1", "B2", "C1", "C2", "D11",
                                                        "D12", "D21"))
    Ak, Bk, Ck, Dk = K["Ak"], K["Bk"], K["Ck"], K["Dk"]
    return (np.block([[A + B2 @ Dk @ C2, B2 @ Ck], [Bk @ C2, Ak]]),
            np.vstack([B1 + B2 @ Dk @ D21, Bk @ D21]),
            np.hstack([C1 + D12 @ Dk @ C2, D12 @ Ck]), D11 + D12 @ Dk @ D21)


def _sigma(A, B, C, D, omegas) -> np.ndarray:
    """sigma_max of C (j w I - A)^-1 B + D at every w, as one stack: LAPACK runs per matrix as
    it did in a loop over w (the same bits), without Python per frequency."""
    n = A.shape[0]
    omegas = np.asarray(omegas, float)
    X = np.linalg.solve(1j * omegas[:, None, None] * np.eye(n) - A,
                        np.broadcast_to(B, (len(omegas),) + B.shape))
    return np.linalg.svd(C @ X + D, compute_uv=False)[:, 0]


def _read_json(path: Path) -> dict:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise CampaignError(f"{path}: cannot read ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise CampaignError(f"{path}: not UTF-8 text (byte {exc.start}): not a controller "
                            f"JSON of lpvfmu") from None
    except json.JSONDecodeError as exc:
        raise CampaignError(f"{path}:{exc.lineno}: invalid JSON ({exc.msg})") from None
    if not isinstance(data, dict):
        raise CampaignError(f"{path}: not a controller JSON of lpvfmu (expected a JSON object, "
                            f"got {type(data).__name__ if data is not None else 'null'})")
    return data


def _check_generalized_plant(plant: Plant, design: Design, declaration: DesignSpec, raw: dict,
                             path: Path) -> None:
    """The JSON's frozen generalized plants equal the model's at every stored rho."""
    gp = generalized_plant(plant, design, declaration)
    cls = class_of_json(raw)
    if cls.check_json_plant(gp, raw, path, plant):     # a class that stores other plants
        return
    measured = cls.json_measurement(gp)    # what the controller reads, if not the plant's y
    for sample in raw.get("samples") or []:
        rho = np.asarray(sample["rho"], float)
        mine = gp.at(rho)
        if measured is not None:
            mine = dict(mine, C2=measured[0], D21=measured[1],
                        D22=np.zeros((measured[0].shape[0], mine["B2"].shape[1])))
        for name in MATRIX_NAMES:
            theirs = np.asarray(sample["plant"][name], float).reshape(mine[name].shape) \
                if np.size(sample["plant"][name]) == mine[name].size else None
            if theirs is None:
                raise CampaignError(f"{path}: generalized plant matrix {name} has another size "
                                    f"than the model's ({plant.source}): regenerate the FMUs")
            scale = max(1.0, float(np.max(np.abs(mine[name]), initial=0.0)))
            diff = float(np.max(np.abs(theirs - mine[name]), initial=0.0))
            if diff > MATRIX_RTOL * scale:
                raise CampaignError(
                    f"{path}: the controller was synthesized for another '{plant.name}' model "
                    f"than {plant.source} (generalized plant {name} differs by {diff:.3g} at "
                    f"rho = {rho.tolist()}): regenerate the FMUs from this model")


def _check_plant_fmu(plant: Plant, comp, path: Path) -> None:
    md = comp.model_description
    if md.modelName != f"{plant.name}_plant":
        raise CampaignError(f"{path}: FMU of '{md.modelName}', not of {plant.name}_plant")
    for name, value in plant.parameters.items():
        var = comp.variables.get(name)
        if var is None:
            raise CampaignError(f"{path}: no parameter '{name}' of model '{plant.name}'")
        mdv = next(v for v in md.modelVariables if v.name == name)
        start = float(mdv.start) if mdv.start is not None else math.nan
        if not math.isclose(start, float(value), rel_tol=1e-12, abs_tol=1e-300):
            raise CampaignError(f"{path}: parameter {name} = {start:g} in the plant FMU but "
                                f"{float(value):g} in {plant.source}: regenerate the FMUs")


def _check_controller_fmu(plant: Plant, design: Design, gamma: float, comp, path: Path,
                          json_path: Path) -> None:
    md = comp.model_description
    expected = f"{plant.name}_{design.name}_controller"
    if md.modelName != expected:
        raise CampaignError(f"{path}: FMU of '{md.modelName}', not of {expected}")
    m = re.search(r"gamma = ([-+0-9.eE]+)", md.description or "")
    if m and not math.isclose(float(m.group(1)), gamma, rel_tol=1e-5):
        raise CampaignError(f"{path}: gamma = {m.group(1)} in the FMU but {gamma:.6g} in "
                            f"{json_path.name}: the FMU and the JSON come from different runs")


def _disturbance_map(plant: Plant, dists, disturbance_max) -> tuple[np.ndarray, tuple[float, ...]]:
    """d_i = M d_in (the physical disturbance divided by the static W3 of its input) and the
    default bound D = 5 |W3| per disturbance input."""
    unames = [v.name for v in plant.inputs]
    by_name = {d.name: d for d in plant.disturbances}
    M = np.zeros((len(unames), len(dists)))
    default = []
    for k, name in enumerate(dists):
        dist = by_name.get(name)
        if dist is None or dist.adds_to not in unames:
            raise CampaignError(f"plant FMU input '{name}' is not a disturbance of model "
                                f"'{plant.name}' that adds to a control input")
        j = unames.index(dist.adds_to)
        w3 = plant.wiring.W3[j]
        if not w3.is_static:
            raise CampaignError(f"{plant.source}: field 'generalized_plant.W3': the campaign "
                                f"needs a static W3 (d_i = d_in / W3); W3 of '{dist.adds_to}' "
                                f"is a filter")
        gain = w3.num[-1] / w3.den[0]
        if gain == 0:
            raise CampaignError(f"{plant.source}: field 'generalized_plant.W3': W3 = 0")
        M[j, k] = 1.0 / gain
        default.append(DISTURBANCE_W3_MULTIPLE * abs(gain))
    return M, _bounds("disturbance_max", disturbance_max, default)


def output_half_range(plant: Plant, declaration: DesignSpec, lower, upper) -> tuple[float, ...]:
    """Per measured output: the largest c with psi(y) in P for every y = t e_i, |t| <= c
    (inf when psi does not depend on y_i), psi the scheduling map of the design `declaration`
    declares; on a geometric grid 1e-4..1e4 (1 % steps)."""
    maps = [plant.numeric(s.map) for s in declaration.scheduling]
    fun = sp.lambdify(plant.y, maps, "numpy")
    lo, hi = np.asarray(lower, float), np.asarray(upper, float)
    ts = np.geomspace(1e-4, 1e4, 1851)
    out = []
    for i in range(len(plant.outputs)):
        reach = math.inf
        for sign in (1.0, -1.0):
            ys = np.zeros((len(plant.outputs), len(ts)))
            ys[i] = sign * ts
            rho = np.array([np.broadcast_to(np.asarray(v, float), ts.shape) for v in fun(*ys)])
            inside = np.all((rho >= lo[:, None] - 1e-12) & (rho <= hi[:, None] + 1e-12), axis=0)
            if not inside.all():
                first_out = int(np.argmin(inside))
                reach = min(reach, float(ts[first_out - 1]) if first_out > 0 else 0.0)
        out.append(reach)
    return tuple(out)


def _reference_bounds(plant: Plant, declaration: DesignSpec, lower, upper, given) -> tuple[float, ...]:
    half = output_half_range(plant, declaration, lower, upper)
    default = []
    for out, c in zip(plant.outputs, half):
        name = out.name
        if not out.tracked:         # a measured-only output has no reference
            continue
        if c == 0.0:
            raise CampaignError(f"{plant.source}: the scheduling map of design '{declaration.name}' leaves "
                                f"P already at {name} = 0: no signal keeps rho in P")
        default.append(REFERENCE_SHARE_OF_RANGE * c if math.isfinite(c) else 1.0)
    return _bounds("reference_max", given, default)


def _bounds(option: str, given, default) -> tuple[float, ...]:
    if given is None:
        return tuple(float(v) for v in default)
    values = [float(given)] * len(default) if np.isscalar(given) else [float(v) for v in given]
    if len(values) != len(default):
        raise CampaignOptionError(option, f"{len(values)} values for {len(default)} channels")
    for v in values:
        if not (math.isfinite(v) and v > 0):
            raise CampaignOptionError(option, f"must be a positive number, got {v:g}")
    return tuple(values)


def _check_run_size(stop_time, step_size) -> None:
    """A campaign's runs stay in a worker's memory: a tighter limit than a run's (checked first,
    so that it is the one named)."""
    numbers = all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                  and v > 0 for v in (stop_time, step_size))
    if numbers and stop_time / step_size > MAX_RUN_STEPS:
        raise CampaignOptionError("stop_time", f"{stop_time / step_size:.3g} steps per run at step "
                                               f"size {step_size:g} s, more than the limit "
                                               f"{MAX_RUN_STEPS} (docs/campaign.md, Limits): shorten "
                                               f"the runs or enlarge the step", f"{stop_time:g}")
