"""The controller-class interface: what every class of controller (l2/li2's change of
variables, li2x's scheduled output injection, the lifted `--sampled` designs, the LTI baseline)
provides to the pipeline's stages.

A stage never asks which class it holds: it asks the registry (`generator.designs.class_of`,
`class_for`, `class_of_json`) for the class of a design, a controller object or a controller
JSON, and calls the methods below. A class lives in one module of `generator/controllers/`;
this module imports nothing from the package, so every layer may name the interface.
"""

from __future__ import annotations

from abc import ABC, abstractmethod


class ControllerClass(ABC):
    """One class of controller, end to end.

    Attributes
    ----------
    name : str
        The key of the registry (`Design.structure`, a controller object's `kind`).
    sampled_class : str or None
        The class a `--sampled` synthesis of this class's designs yields (None: refused, with
        `sampled_refusal` as the reason).
    continuous : bool
        The controller is a continuous-time system with frozen-rho matrices (frequency
        responses, sensitivities, a continuous-time reference exist); False for a difference
        equation that exists at its step h only.
    synthesis_cost : int
        Relative wall time of its synthesis: the costlier classes are started first when
        designs run in parallel.
    limits_refusal : str or None
        Why the class cannot run with the model's actuator limits (None: it can); checked
        before any synthesis.
    divides_by_i_minus_yx : bool
        Its realization divides by I - Y X (the change of variables): the condition number of
        I - Y X bounds the digits its matrices lose (the report says so).
    """

    name: str = ""
    sampled_class: str | None = None
    sampled_refusal: str = ""
    continuous: bool = True
    synthesis_cost: int = 1
    divides_by_i_minus_yx: bool = True
    limits_refusal: str | None = None

    # ---- what it supports: refusals before any synthesis --------------------------------

    def export_refusal(self, kind: str) -> str | None:
        """Why export `kind` ('ssp', 'container', 'mat', 'c') cannot carry this class (None:
        it can)."""
        return None

    def check_design(self, plant, design, declaration, step_size, overrides: dict) -> object:
        """The checks of the model file and the options this class needs before any
        synthesis (an LpvFmuError naming the field otherwise); returns what the synthesis needs
        from them (None by default)."""
        return None

    def input_scheduling_refusal(self, design) -> str | None:
        """Why the controller of `design` cannot form a scheduling map of its own control
        inputs u without an algebraic loop (None: it can)."""
        return None

    def design_fix(self, design) -> str:
        """What to change in the model when `check_design` refuses it (`lpvfmu check`)."""
        return ""

    # ---- synthesis, realization, verification --------------------------------------------

    @abstractmethod
    def design(self, plant, design, declaration, preset: str, overrides: dict, *, checked,
               check: bool, step_size: float | None, advice_steps, t0: float):
        """Synthesize, realize and (check=True) verify: (incremental, realized, DesignReport).
        `overrides`: the fields of the preset's SynthesisOptions to replace; `checked`: what
        `check_design` returned; `t0`: when the design started (perf_counter)."""

    @abstractmethod
    def guarantee(self, design, options, n_rho: int, checked=None):
        """The guarantee record (synthesis/guarantee.Guarantee) of `design` synthesized by this
        class with `options` (a SynthesisOptions); `checked`: what `check_design` returned.
        Every text about what gamma means comes from it."""

    @abstractmethod
    def realize(self, incremental):
        """The controller that runs, from the synthesized one."""

    @abstractmethod
    def verify(self, gp, realized, step_size: float, advice_steps=None):
        """The verification of the realized controller (a Verification-like record)."""

    def checks(self, verification) -> list:
        """The lines (synthesis/verify.Check) of a `Verification` of this class."""
        raise NotImplementedError(f"{self.name}: its verification lists its own checks")

    # ---- the controller's matrices ------------------------------------------------------

    @abstractmethod
    def frozen(self, controller, rho):
        """(A, B, C, D) of the controller frozen at rho (`controller`: the synthesized or the
        realized one): dK(rho), the LTI system whose closed loop with `frozen_plant` the
        synthesis bounds by gamma (for li2 the realized K has the same frozen transfer
        function, verify.py checks it); its inputs are `frozen_inputs`."""

    def frozen_inputs(self, controller) -> tuple[str, ...]:
        """The names of what `frozen` takes as inputs: e = r - y (e_<y> for several outputs)."""
        ys = tuple(getattr(controller, "incremental", controller).input_names)
        return tuple(f"e_{y}" if len(ys) > 1 else "e" for y in ys)

    def frozen_plant(self, gp, controller, rho) -> dict:
        """The generalized plant at frozen rho as this class's closed loop uses it (A, B1, B2,
        C1, C2, D11, D12, D21, D22): with `frozen(controller, rho)` its lower LFT is the loop."""
        return dict(gp.at(rho))

    def step_size(self, controller) -> float | None:
        """The communication step the controller is bound to (None: any step)."""
        return None

    # ---- code generation ----------------------------------------------------------------

    @abstractmethod
    def fmu_sources(self, controller, plant, fmi_version: int, model_source: str | None):
        """The FmuSources of its controller FMU (fmu/codegen.render_component)."""

    def c_library(self, realized, **options) -> dict[str, str]:
        """The files of `lpvfmu export c` (name -> text) for a class whose `export_refusal('c')`
        is None; `options`: model, step_size, source, json_name, limits (interop/c_export.py)."""
        raise NotImplementedError(f"{self.name}: {self.export_refusal('c')}")

    def kernel_context(self, plant, controller) -> dict | None:
        """The class's part of the compiled reference kernel's template context (None: the
        kernel's common loop covers it)."""
        return None

    # ---- reference simulations ----------------------------------------------------------

    @abstractmethod
    def references(self, controller) -> tuple:
        """(sampled_data_reference, continuous_reference or None) of the class: the functions
        of experiment/ that simulate its loop."""

    # ---- the controller JSON ------------------------------------------------------------

    @abstractmethod
    def to_json(self, incremental, plant, gp, verification) -> dict:
        """The controller JSON (interop/controller_json.py documents the format)."""

    @abstractmethod
    def from_json(self, data: dict, source: str) -> tuple:
        """(incremental, realized) exactly from the JSON; LpvFmuError naming `source`."""

    def json_conditioning(self, data: dict) -> dict | None:
        """The conditioning of the JSON's realization (report/frozen.py), or None for the
        common change-of-variables formula."""
        return None

    def check_json_plant(self, gp, data: dict, path, plant) -> bool:
        """Compare the JSON's stored plants with `gp`; True when this class did the
        comparison (False: the common frozen-plant comparison applies)."""
        return False

    def json_measurement(self, gp):
        """(C, D) of what the controller reads, as its JSON stores the frozen plant (None:
        the generalized plant's own C2, D21)."""
        return None

    # ---- the campaign -------------------------------------------------------------------

    def campaign_bounds(self, incremental, data: dict):
        """(frozen, sampled) figures of the campaign for a class whose gamma bounds the held
        ratios at its own step; None: the JSON's frozen peaks and sampled-data norm apply."""
        return None

    def verdict_by_kind(self) -> bool:
        """The campaign judges each kind of ratio against its own bound (li2x)."""
        return False

    def __repr__(self) -> str:
        return f"<controller class {self.name}>"
