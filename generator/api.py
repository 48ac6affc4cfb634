"""The public objects: a designed controller, its generalized plant, a simulation's result.

They hold the stages' objects and call one stage function per operation (the controller
frozen at rho: `synthesis.frozen`; its FMU: `fmu.build`; its C library: `interop.c_export`;
a run: `experiment.runs`), so nothing here depends on which controller class a design has.
Every object prints on one screen and shows as a small table in a notebook (`_repr_html_`).

    >>> import generator as lpv
    >>> plant = lpv.builtin_model()
    >>> controllers = {d: lpv.design_controller(plant, d) for d in plant.designs}  # doctest: +SKIP
    >>> controllers["li2"].to_control(0.5)  # doctest: +SKIP
"""

from __future__ import annotations

import html
import json
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from .errors import LpvFmuError, OptionError
from .model.plant import Plant, shorten
from .synthesis import design as _design
from .synthesis import frozen as _frozen
from .synthesis.design import DesignReport

#: at most this many verification lines in a repr (the rest: `.verification.checks()`)
_REPR_CHECKS = 6


def _needs(package: str, what: str):
    """`package` imported, or ImportError saying which optional dependency `what` needs."""
    import importlib
    try:
        return importlib.import_module(package)
    except ImportError:
        # the import name is the distribution's for the three packages asked for here
        raise ImportError(f"{what} needs the optional package '{package}' "
                          f"(pip install {package})") from None


def _state_space(system: _frozen.FrozenSystem, name: str):
    """A `control.StateSpace` of `system`, with its signal names."""
    control = _needs("control", "to_control")
    return control.ss(system.A, system.B, system.C, system.D,
                      0 if system.dt is None else system.dt, inputs=list(system.inputs),
                      outputs=list(system.outputs), states=list(system.states), name=name)


def _table(rows: Sequence[tuple[str, str]], title: str) -> str:
    body = "".join(f"<tr><th style='text-align:left'>{html.escape(k)}</th>"
                   f"<td style='text-align:left'>{html.escape(v)}</td></tr>" for k, v in rows)
    return f"<div><b>{html.escape(title)}</b><table>{body}</table></div>"


def _text(rows: Sequence[tuple[str, str]], title: str) -> str:
    width = max([16] + [len(k) + 2 for k, _ in rows])
    return "\n".join([shorten(title)] + [shorten(f"  {k:<{width}}{v}") for k, v in rows])


@dataclass(frozen=True, eq=False)
class GeneralizedPlant:
    """The generalized plant a controller was synthesized on, with its own names::

        x' = A(rho) x + B1(rho) w + B2(rho) u
        z  = C1(rho) x + D11 w + D12 u        (z: the weighted errors and control inputs)
        e  = C2(rho) x + D21 w + D22 u        (what the controller reads)

    With the paper's tracking wiring e = r - y, so C2 = -C of the (incremental or primal)
    embedding, not the plant's C: the plant's own Jacobians are `Plant.jacobian`. States are
    the embedding's followed by the weights' (`states`); `w` are the references and input
    disturbances, `z` the weighted outputs, `u` the control inputs, `e` the measurement.
    For li2x (scheduled output injection) the controller reads [r; y] instead of e: `frozen`
    gives C2 and D21 of that measurement, as the controller's closed loop uses them.

    Attributes
    ----------
    states, w, z, u, e : tuple of str
        The names of the state, of the exogenous inputs, of the performance outputs, of the
        control inputs and of the measurement.
    stage : generator.lpv.genplant.GeneralizedPlant
        The stage object (its matrices affine in rho, `Affine`).
    """

    stage: object
    controller: object        # the realized controller: which measurement it reads

    @property
    def states(self) -> tuple[str, ...]:
        """The states: the embedding's, then the weights' (x_W1_i, x_W2_i, x_W3_i)."""
        return tuple(self.stage.state_names)

    @property
    def w(self) -> tuple[str, ...]:
        """The exogenous inputs: references r_<y>, input disturbances d_i_<u>."""
        return tuple(self.stage.w_names)

    @property
    def z(self) -> tuple[str, ...]:
        """The performance outputs: W1 e per measured output, W2 u per control input."""
        return tuple(self.stage.z_names)

    @property
    def u(self) -> tuple[str, ...]:
        """The control inputs."""
        return tuple(self.controller.incremental.output_names)

    @property
    def e(self) -> tuple[str, ...]:
        """What the controller reads: e = r - y (li2x: r and y)."""
        return _frozen.frozen_controller(self.controller, self._middle()).inputs

    @property
    def embedding(self) -> str:
        """'primal' (the plant factorized) or 'incremental' (its Jacobians)."""
        return self.stage.lpv.form

    def _middle(self) -> np.ndarray:
        inc = self.controller.incremental
        return 0.5 * (np.asarray(inc.lower, float) + np.asarray(inc.upper, float))

    def frozen(self, rho) -> dict[str, np.ndarray]:
        """The nine matrices at the frozen `rho`, named as in the paper: A, B1, B2, C1, C2,
        D11, D12, D21, D22 (C2, D21 those of the measurement the controller reads; for a
        `--sampled` controller the lifted discrete-time plant at its step h).

        Parameters
        ----------
        rho : float or sequence of float
            A point of the scheduling range.

        Returns
        -------
        dict of str to numpy.ndarray
        """
        return _frozen.frozen_generalized_plant(self.stage, self.controller, rho)

    def to_control(self, rho):
        """The frozen generalized plant as a `control.StateSpace` (python-control), inputs
        [w; u], outputs [z; e]: `P.lft(controller.to_control(rho))` is the closed loop
        (discrete-time, lifted, for a `--sampled` controller).

        Parameters
        ----------
        rho : float or sequence of float

        Returns
        -------
        control.StateSpace
        """
        return _state_space(_frozen.generalized_plant_system(self.stage, self.controller, rho),
                            "generalized_plant")

    def _rows(self) -> list[tuple[str, str]]:
        return [("embedding", self.embedding), ("states", ", ".join(self.states)),
                ("w (exogenous)", ", ".join(self.w)), ("z (performance)", ", ".join(self.z)),
                ("u (control)", ", ".join(self.u)), ("e (measured)", ", ".join(self.e)),
                ("equations", "x' = A x + B1 w + B2 u; z = C1 x + D11 w + D12 u; "
                              "e = C2 x + D21 w"),
                ("note", "e = r - y, so C2 = -C of the embedding (the plant's own: "
                         "Plant.jacobian)")]

    def __repr__(self) -> str:
        return _text(self._rows(), f"GeneralizedPlant of design {self.stage.design} "
                                   f"({len(self.states)} states)")

    def _repr_html_(self) -> str:
        return _table(self._rows(), f"Generalized plant of design {self.stage.design}")


@dataclass(frozen=True, eq=False)
class Controller:
    """A designed controller: synthesized, realized and (unless check=False) verified.

    Made by `generator.design_controller`. It unpacks (and indexes) as the stage triple
    ``incremental, realized, report = controller`` that `build_fmus` and the stage functions
    take.

    Attributes
    ----------
    plant : Plant
        The model it was designed for.
    incremental : object
        The synthesized dK(rho) (the stage's object; its class depends on the design).
    realized : object
        The controller that runs in the FMU.
    report : DesignReport
        How it was obtained: the LMI solution, the verification, the timings.

    Examples
    --------
    >>> import generator as lpv
    >>> ctrl = lpv.design_controller(lpv.builtin_model(), "li2")  # doctest: +SKIP
    >>> A, B, C, D = ctrl.frozen(0.5)  # doctest: +SKIP
    >>> ctrl.to_control(0.5).poles()  # doctest: +SKIP
    """

    plant: Plant
    incremental: object
    realized: object
    report: DesignReport

    # the stage triple, for code written against design_controller's tuple: unpacking and
    # indexing (controller[1] is the realized controller) work as they did
    def __iter__(self):
        return iter((self.incremental, self.realized, self.report))

    def __getitem__(self, index):
        return (self.incremental, self.realized, self.report)[index]

    def __len__(self) -> int:
        return 3

    @property
    def design(self) -> str:
        """The design's name ('l2', 'li2', 'li2x', ...)."""
        return str(self.report.design)

    @property
    def gamma(self) -> float:
        """The synthesized bound gamma (what it bounds: `guarantee`)."""
        return float(self.incremental.gamma)

    @property
    def guarantee(self):
        """The guarantee record (`generator.synthesis.guarantee.Guarantee`): its `kind`
        ('l2_gain', 'velocity_gain', 'incremental_gain'), rate scope, region; `.text()`."""
        return self.incremental.guarantee

    @property
    def verification(self):
        """The verification on a fine grid of rho (`.passed`, `.checks()`); None when the
        controller was designed with check=False."""
        return self.report.verification

    @property
    def generalized_plant(self) -> GeneralizedPlant:
        """The generalized plant it was synthesized on (`GeneralizedPlant`)."""
        return GeneralizedPlant(self.report.generalized_plant, self.realized)

    @property
    def scheduling(self) -> dict[str, tuple[float, float]]:
        """Each scheduling variable -> its range (lower, upper)."""
        inc = self.incremental
        return {n: (float(lo), float(hi)) for n, lo, hi in
                zip(inc.scheduling_names, inc.lower, inc.upper)}

    def frozen(self, rho) -> _frozen.FrozenSystem:
        """The controller at the frozen scheduling point `rho`: the synthesized dK(rho).

        For l2 that is the controller that runs; li2's FMU runs its primal realization K, whose
        frozen transfer function is the same (the verification checks K(jw) = dK(jw)); a
        `--sampled` controller is discrete-time (`dt` = its step h, shift form).

        Parameters
        ----------
        rho : float or sequence of float
            A point of the scheduling range (`scheduling`); outside it an OptionError.

        Returns
        -------
        FrozenSystem
            Unpacks as (A, B, C, D); also `dt`, `inputs` (e = r - y; li2x: r and y),
            `outputs` (u), `states`, `poles`.
        """
        return _frozen.frozen_controller(self.realized, rho)

    def closed_loop(self, rho) -> _frozen.FrozenSystem:
        """The frozen closed loop w -> z of the generalized plant and `frozen(rho)` (lower
        LFT): its H-infinity norm is at most gamma (what the verification checks).

        Parameters
        ----------
        rho : float or sequence of float

        Returns
        -------
        FrozenSystem
            Unpacks as (A, B, C, D); `poles` are the closed loop's.
        """
        return _frozen.frozen_closed_loop(self.report.generalized_plant, self.realized, rho)

    def to_control(self, rho):
        """`frozen(rho)` as a `control.StateSpace` (python-control, imported here: an optional
        dependency), with the signal names.

        Parameters
        ----------
        rho : float or sequence of float

        Returns
        -------
        control.StateSpace
        """
        return _state_space(self.frozen(rho), f"{self.design}_controller")

    def build_fmu(self, path: str | Path, *, fmi_version: int | None = None,
                  write_json: bool = True) -> Path:
        """Build the controller FMU at `path` and, with `write_json`, its controller JSON
        beside it (`<stem>.json`: what `simulate` needs for the reference simulations).

        Parameters
        ----------
        path : path
            The FMU's file name (`.fmu`).
        fmi_version : {2, 3}, optional
            Default: `generator.fmu.versions.DEFAULT_FMI_VERSION`.
        write_json : bool

        Returns
        -------
        pathlib.Path
            The FMU.
        """
        from .fmu.build import build_controller_fmu
        from .fmu.versions import DEFAULT_FMI_VERSION
        from .interop.controller_json import write_controller_json

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        build_controller_fmu(self.realized, self.plant, path,
                             fmi_version=DEFAULT_FMI_VERSION if fmi_version is None else fmi_version,
                             model_source=self.plant.source)
        if write_json:
            write_controller_json(path.with_suffix(".json"), self.incremental, self.plant,
                                  self.report.generalized_plant, self.verification)
        return path

    def export_c(self, out_dir: str | Path, *, step_size: float | None = None) -> Path:
        """Write the controller as a standalone C99 library into `out_dir` (what
        `lpvfmu export c` writes; designs it does not cover are refused with the reason).

        Parameters
        ----------
        out_dir : path
            The library's folder.
        step_size : float, optional
            The fixed step h (default: the model's experiment step).

        Returns
        -------
        pathlib.Path
            The folder.
        """
        from .experiment.cases import experiment_plan
        from .interop.c_export import export_c
        from .interop.controller_json import write_controller_json

        h = experiment_plan(self.plant).step_size if step_size is None else step_size
        stem = f"{self.plant.name}_{self.design}_controller"
        with tempfile.TemporaryDirectory(prefix="lpvfmu-export-") as tmp:
            write_controller_json(Path(tmp) / f"{stem}.json", self.incremental, self.plant,
                                  self.report.generalized_plant, self.verification)
            return export_c(out_dir, fmus_dir=tmp, model=self.plant.name, design=self.design,
                            step_size=h)

    def simulate(self, out_dir: str | Path, *, reference=None, disturbance=None,
                 stop_time: float | None = None, step_size: float | None = None,
                 fmi_version: int | None = None, engine: str = "fmpy", fmus=None) -> Simulation:
        """Co-simulate the closed loop of the plant's FMU and this controller's FMU
        (`generator.simulate`), built into `out_dir` unless `fmus` has them; the run's files
        go to `out_dir/run` (with `fmus`: to `out_dir`).

        Parameters
        ----------
        out_dir : path
        fmus : GeneratedSet, optional
            What `build_fmus` returned for a set holding this design: its FMUs are run.
        reference, disturbance : Signal, str, float or sequence, optional
            Default: the first case of the model's [experiment] (else the default step).
        stop_time, step_size : float, optional
            Default: the model's experiment (the step of a `--sampled` design: its own h).
        fmi_version : {2, 3}, optional
        engine : {'fmpy', 'c'}

        Returns
        -------
        Simulation
        """
        from .experiment.cases import experiment_plan
        from .fmu.versions import DEFAULT_FMI_VERSION
        from .workflow import build_fmus

        if step_size is None:
            # a --sampled design runs at the step it was synthesized for (its record says it)
            step_size = self.guarantee.step
        plan = experiment_plan(self.plant, stop_time=stop_time, step_size=step_size)
        case = plan.cases[0]
        run_dir = Path(out_dir)
        if fmus is None:
            fmus = build_fmus(self.plant, {self.design: self}, out_dir,
                              fmi_version=DEFAULT_FMI_VERSION if fmi_version is None else fmi_version)
            run_dir = run_dir / "run"
        if self.design not in fmus.controller_fmus:
            raise OptionError("fmus", f"the set holds no {self.design} controller (it holds "
                              f"{', '.join(fmus.controller_fmus) or 'none'})")
        return simulate(fmus.plant_fmu, fmus.controller_fmus[self.design], run_dir,
                        reference=case.reference if reference is None else reference,
                        disturbance=case.disturbance if disturbance is None else disturbance,
                        options=plan.options, progress=False, engine=engine)

    def _rows(self) -> list[tuple[str, str]]:
        inc = self.incremental
        g = self.guarantee
        k = self.frozen(self._middle())
        rows = [("gamma", f"{self.gamma:.6g}"),
                ("guarantee", f"{g.kind}: {g.claim()}"),
                ("scheduling", ", ".join(f"{n} in [{lo:g}, {hi:g}]"
                                         for n, (lo, hi) in self.scheduling.items()) or "none"),
                ("signals", f"{', '.join(k.inputs)} -> {', '.join(inc.output_names)}; "
                            f"{self.realized.n_states} states" + (
                                "" if k.dt is None else f"; discrete time, h = {k.dt:g} s")),
                ("synthesis", f"preset {self.report.preset}, {self.report.synthesis.status}")]
        ver = self.verification
        if ver is None:
            rows.append(("verification", "not run (check=False)"))
            return rows
        checks = ver.checks()
        rows.append(("verification", "passed" if ver.passed else "FAILED"))
        rows += [(f"  {c.state}", f"{c.name}: {c.measured}") for c in checks[:_REPR_CHECKS]]
        if len(checks) > _REPR_CHECKS:
            rows.append(("", f"... {len(checks) - _REPR_CHECKS} more (.verification.checks())"))
        return rows

    def _middle(self) -> np.ndarray:
        inc = self.incremental
        return 0.5 * (np.asarray(inc.lower, float) + np.asarray(inc.upper, float))

    def _title(self) -> str:
        return f"Controller {self.design} of {self.plant.name!r} ({self.report.design.label})"

    def __repr__(self) -> str:
        return _text(self._rows(), self._title())

    def _repr_html_(self) -> str:
        return _table(self._rows(), self._title())


def design_controller(plant: Plant, design: str | None = None, preset: str | None = None,
                      **options) -> Controller:
    """Synthesize, realize and verify the controller of `design` for `plant`.

    Parameters
    ----------
    plant : Plant
        The model (`load_model`, `builtin_model`, `model_from_dict`).
    design : str, optional
        One of the designs the model declares (`plant.designs`); default 'li2'.
    preset : str, optional
        'default' or 'paper' (the paper's numbers); default 'default'.
    **options
        As `generator.synthesis.design.design_controller`: check, step_size, sampled,
        advice_steps and the synthesis options (lyapunov, rate_bound, points, grid_points, ...).

    Returns
    -------
    Controller
        Unpacks as (incremental, realized, report), the stage triple.

    Raises
    ------
    LpvFmuError
        A design the model does not declare, bad options, an infeasible synthesis.

    Examples
    --------
    >>> import generator as lpv
    >>> plant = lpv.builtin_model()
    >>> ctrl = {d: lpv.design_controller(plant, d) for d in plant.designs}  # doctest: +SKIP
    """
    from .designs import DEFAULT_DESIGN
    from .synthesis.options import DEFAULT_PRESET

    # looked up at call time: the stage function stays the one source (and what a test patches)
    incremental, realized, report = _design.design_controller(
        plant, DEFAULT_DESIGN if design is None else design,
        DEFAULT_PRESET if preset is None else preset, **options)
    return Controller(plant, incremental, realized, report)


@dataclass(frozen=True, eq=False)
class Simulation:
    """The result of one closed-loop co-simulation: its trajectory and its report.

    Attributes
    ----------
    folder : pathlib.Path
        Where the run wrote trajectory.csv and report.json.
    report : dict
        report.json: the signals, the options, `metrics`, the deviations from the references.
    columns : tuple of str
        The trajectory's columns (the model's names: r, d_in, y, the states, u, rho, ...);
        `sim["y"]` is one of them as an array, `sim.time` the time.
    """

    folder: Path
    report: Mapping
    columns: tuple[str, ...]
    data: np.ndarray              # time first, then `columns`

    @classmethod
    def from_folder(cls, folder: str | Path) -> Simulation:
        """The run written in `folder` (by `simulate`, `lpvfmu simulate` or `generate`).

        Parameters
        ----------
        folder : path
            A folder with trajectory.csv and report.json.

        Returns
        -------
        Simulation
        """
        from .errors import SimulationError

        folder = Path(folder)
        try:
            report = json.loads((folder / "report.json").read_text())
            with open(folder / "trajectory.csv") as fh:
                header = fh.readline().strip().split(",")
                data = np.loadtxt(fh, delimiter=",", ndmin=2)
        except (OSError, ValueError) as exc:
            raise SimulationError(f"{folder}: not a run folder ({exc})") from None
        if data.size == 0:
            data = np.zeros((0, len(header)))
        return cls(folder, report, tuple(header[1:]), data)

    @property
    def time(self) -> np.ndarray:
        """The communication points (s)."""
        return self.data[:, 0]

    def __getitem__(self, column: str) -> np.ndarray:
        try:
            return self.data[:, 1 + self.columns.index(column)]
        except ValueError:
            raise KeyError(f"no column {column!r} (columns: {', '.join(self.columns)})") from None

    @property
    def metrics(self) -> dict:
        """The run's figures (max |e| over the last window, rho's range, time saturated, ...)."""
        return dict(self.report.get("metrics") or {})

    @property
    def deviation(self) -> dict | None:
        """Max deviation of the co-simulation from the sampled-data (and continuous) reference
        simulations; None when they were not run (no controller JSON)."""
        return self.report.get("deviation")

    def to_numpy(self) -> np.ndarray:
        """The trajectory as an array: column 0 the time, then `columns` in order."""
        return self.data.copy()

    def to_pandas(self):
        """The trajectory as a `pandas.DataFrame` indexed by time (pandas: optional)."""
        pd = _needs("pandas", "to_pandas")
        frame = pd.DataFrame(self.data[:, 1:], columns=list(self.columns),
                             index=pd.Index(self.time, name="time"))
        return frame

    def plot(self, columns: Sequence[str] | None = None):
        """A matplotlib figure of the run, one axes per signal group: the references with the
        outputs, the control inputs, the scheduling variables (default), or one axes per
        name in `columns`.

        Parameters
        ----------
        columns : sequence of str, optional
            Names of `columns` to draw, one axes each.

        Returns
        -------
        matplotlib.figure.Figure
        """
        _needs("matplotlib", "plot")
        from matplotlib.figure import Figure  # no pyplot: no global state, no GUI backend

        groups = [[c] for c in columns] if columns is not None else self._groups()
        fig = Figure(figsize=(8, 2.2 * len(groups)), layout="constrained")
        axes = fig.subplots(len(groups), 1, sharex=True, squeeze=False)[:, 0]
        for ax, group in zip(axes, groups):
            for c in group:
                ax.plot(self.time, self[c], label=c)
            ax.legend(loc="best", fontsize="small")
            ax.grid(True, alpha=0.3)
        axes[-1].set_xlabel("time (s)")
        return fig

    def _groups(self) -> list[list[str]]:
        """The references with the outputs they track, the control inputs, the scheduling
        variables (from the FMUs' variables when they are still there), else every column."""
        try:
            groups = _signal_groups(self.report["plant_fmu"], self.report["controller_fmu"])
        except (KeyError, TypeError, LpvFmuError):
            groups = []
        groups = [[c for c in g if c in self.columns] for g in groups]
        return [g for g in groups if g] or [[c] for c in self.columns[:6]]

    def _rows(self) -> list[tuple[str, str]]:
        r = self.report
        m = self.metrics
        rows = [("horizon", f"{r.get('stop_time', float('nan')):g} s at h = "
                            f"{r.get('step_size', float('nan')):g} s, {r.get('mode', '')}"),
                ("complete", str(r.get("complete"))),
                ("reference", str(r.get("reference_signal"))),
                ("disturbance", str(r.get("disturbance_signal"))),
                ("columns", ", ".join(self.columns))]
        shown = ("max_abs_e_last", "overshoot_percent", "settling_time", "max_rho", "min_rho",
                 "time_saturated")
        rows += [(k, f"{m[k]:.4g}") for k in shown if isinstance(m.get(k), (int, float))]
        dev = self.deviation or {}
        rows += [(f"vs {k} reference", f"max |dy| {v.get('max_abs_dy', float('nan')):.3g}")
                 for k, v in dev.items() if isinstance(v, Mapping)]
        return rows

    def __repr__(self) -> str:
        return _text(self._rows(), f"Simulation in {self.folder} ({len(self.time)} points)")

    def _repr_html_(self) -> str:
        return _table(self._rows(), f"Simulation in {self.folder}")


def _signal_groups(plant_fmu, controller_fmu) -> list[list[str]]:
    """[references + measured outputs, control inputs, scheduling variables] of a loop."""
    from .sim.closed_loop import closed_loop_connections
    from .sim.fmi import inspect_fmu

    conns, refs, _ = closed_loop_connections(plant_fmu, controller_fmu)
    ys = [src.split(".", 1)[1] for src, _ in conns if src.startswith("plant.")]
    us = [src.split(".", 1)[1] for src, _ in conns if src.startswith("controller.")]
    ctrl = inspect_fmu(controller_fmu, "controller")
    rhos = [v.name for v in ctrl.variables.values() if v.causality == "output"
            and v.name not in us and not v.name.endswith("_unsat")]
    return [list(refs) + ys, us, rhos]


def simulate(plant_fmu: str | Path, controller_fmu: str | Path, out_dir: str | Path,
             **options) -> Simulation:
    """Co-simulate a plant FMU and a controller FMU in closed loop (with the reference
    simulations when the controller JSON lies beside its FMU) and return the result.

    Parameters
    ----------
    plant_fmu, controller_fmu : path
        The generated FMUs (`build_fmus`, `Controller.build_fmu`, `lpvfmu generate`).
    out_dir : path
        Where trajectory.csv and report.json are written.
    **options
        As `generator.experiment.runs.simulate`: reference, disturbance (required), stop_time,
        step_size, mode, options, model, progress, engine.

    Returns
    -------
    Simulation
    """
    from .experiment.runs import simulate as run

    run(plant_fmu, controller_fmu, out_dir, **options)
    return Simulation.from_folder(out_dir)
