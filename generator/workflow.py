"""The main job's last stage before the experiment: a model's whole set of FMUs, written together.

`build_fmus` builds `<model>_plant.fmu` and, per design, `<model>_<design>_controller.fmu` and
its `.json` in a staging folder inside the output folder and moves them into place only when
every one is built: a failed build or Ctrl-C leaves the output folder as it was.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

from .files import staged_folder
from .fmu.build import build_controller_fmu, build_plant_fmu
from .fmu.versions import DEFAULT_FMI_VERSION
from .interop.controller_json import write_controller_json
from .model.plant import Plant
from .synthesis.design import DesignReport
from .synthesis.realization import IncrementalController, RealizedController


@dataclass(frozen=True)
class GeneratedSet:
    """The files `build_fmus` wrote, and the controllers in them."""

    plant_fmu: Path
    controller_fmus: dict[str, Path]
    controller_jsons: dict[str, Path]
    controllers: dict[str, RealizedController]

    def fmus(self) -> dict[str, Path]:
        """'plant' and each design -> its FMU."""
        return {"plant": self.plant_fmu, **self.controller_fmus}

    def files(self) -> list[Path]:
        return [self.plant_fmu] + [p for d in self.controller_fmus
                                   for p in (self.controller_fmus[d], self.controller_jsons[d])]


def build_fmus(plant: Plant,
               designed: Mapping[str, tuple[IncrementalController, RealizedController, DesignReport]],
               out_dir: str | Path, *, fmi_version: int = DEFAULT_FMI_VERSION,
               platforms: Sequence[str] | str = ("native",)) -> GeneratedSet:
    """Build the plant FMU and every designed controller's FMU and JSON into `out_dir`.

    Parameters
    ----------
    plant : Plant
        The model (`generator.load_model`).
    designed : mapping
        design -> a `generator.Controller` (`generator.design_controller`) or the stage triple
        (incremental, realized, report) it unpacks as.
    out_dir : path
        Output folder (created if needed); all files appear together or none does.
    fmi_version : {2, 3}
    platforms : 'native', 'all', or a sequence / comma-separated list of platform names
        The binaries every FMU carries (`generator.fmu.platforms`; other than the host's need
        zig, `pip install lpvfmu[cross]`).

    Returns
    -------
    GeneratedSet
    """
    out_dir = Path(out_dir)
    designed = {d: tuple(t) for d, t in designed.items()}
    stems = {d: f"{plant.name}_{d}_controller" for d in designed}
    with staged_folder(out_dir) as stage:
        # the plant first: its C comes from the user's equations, the likelier one to fail
        build_plant_fmu(plant, stage / f"{plant.name}_plant.fmu", fmi_version=fmi_version,
                        model_source=plant.source, platforms=platforms)
        def controller(design):
            inc, realized, report = designed[design]
            build_controller_fmu(realized, plant, stage / f"{stems[design]}.fmu",
                                 fmi_version=fmi_version, model_source=plant.source,
                                 platforms=platforms)
            write_controller_json(stage / f"{stems[design]}.json", inc, plant,
                                  report.generalized_plant, report.verification)

        # the controllers two at a time: most of a build is the C compiler's process
        pool = ThreadPoolExecutor(max_workers=2)
        try:
            for future in [pool.submit(controller, d) for d in designed]:
                future.result()
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
    return GeneratedSet(plant_fmu=out_dir / f"{plant.name}_plant.fmu",
                        controller_fmus={d: out_dir / f"{s}.fmu" for d, s in stems.items()},
                        controller_jsons={d: out_dir / f"{s}.json" for d, s in stems.items()},
                        controllers={d: t[1] for d, t in designed.items()})
