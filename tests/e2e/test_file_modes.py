"""Every kind of file lpvfmu writes gets the usual mode, 0666 & ~umask (0644 under umask 022),
not mkstemp's 0600: FMU, controller JSON, trajectory CSV, report JSON, PNG, SSP, .mat and the
container FMU -- each written the way the commands write it."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import numpy as np
import pytest

from generator.files import atomic_output, default_file_mode, staged_folder


@pytest.fixture
def umask():
    """Set a umask for the test; the old one is restored afterwards."""
    old = os.umask(0o022)
    os.umask(old)

    def set_mask(mask: int) -> None:
        os.umask(mask)
    yield set_mask
    os.umask(old)


def mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


@pytest.mark.parametrize("mask, expected", [(0o022, 0o644), (0o027, 0o640), (0o002, 0o664)])
def test_default_mode_follows_the_umask(umask, tmp_path, mask, expected):
    umask(mask)
    assert default_file_mode() == expected
    with atomic_output(tmp_path / "a.txt") as tmp:
        tmp.write_text("a")
    with staged_folder(tmp_path / "set") as stage:
        (stage / "b.txt").write_text("b")
        (stage / "sub").mkdir()
        (stage / "sub" / "c.txt").write_text("c")
    assert [mode(p) for p in (tmp_path / "a.txt", tmp_path / "set" / "b.txt",
                              tmp_path / "set" / "sub" / "c.txt")] == [expected] * 3
    assert not list((tmp_path / "set").glob(".lpvfmu-staging-*"))


@pytest.fixture(scope="module")
def generated(designs, tmp_path_factory):
    """The files of generate (FMUs, JSON), simulate (CSV, report), a figure, the exports (SSP,
    .mat, container FMU), all written under umask 022."""
    from generator.experiment.plots import _save
    from generator.experiment.runs import simulate
    from generator.interop.exports import export_loop
    from generator.workflow import build_fmus

    old = os.umask(0o022)
    try:
        root = tmp_path_factory.mktemp("modes")
        plant = designs.plant("duffing")
        built = build_fmus(plant, {"li2": designs.get("li2", check=False)}, root / "fmus")
        simulate(built.plant_fmu, built.controller_fmus["li2"], root / "run", reference="step:0:0.3:0.05",
                 disturbance=0.0, stop_time=0.1, step_size=1e-3, progress=False)
        from generator.experiment.charts import Chart, Panel, Series, render_png
        chart = Chart(panels=(Panel(series=(Series(np.arange(3.0), np.arange(3.0)),)),),
                      width=200, height=150)
        _save(render_png(chart), root / "figure.png")
        common = dict(fmus_dir=root / "fmus", model="duffing", design="li2", reference="step:0:0.3:0.05",
                      disturbance=0.0, stop_time=0.1, step_size=1e-3)
        files = {"plant FMU": built.plant_fmu, "controller FMU": built.controller_fmus["li2"],
                 "controller JSON": built.controller_jsons["li2"],
                 "trajectory CSV": root / "run" / "trajectory.csv",
                 "report JSON": root / "run" / "report.json", "PNG": root / "figure.png",
                 "SSP": export_loop("ssp", out=root / "loop.ssp", **common),
                 ".mat": export_loop("mat", out=root / "controller.mat", **common),
                 "container FMU": export_loop("container", out=root / "loop.fmu", **common)}
    finally:
        os.umask(old)
    return files


@pytest.mark.parametrize("kind", ["plant FMU", "controller FMU", "controller JSON", "trajectory CSV",
                                  "report JSON", "PNG", "SSP", ".mat", "container FMU"])
def test_every_generated_file_is_0644_under_umask_022(generated, kind):
    path = generated[kind]
    assert path.is_file() and path.stat().st_size > 0
    assert oct(mode(path)) == oct(0o644), f"{kind} {path.name}: {oct(mode(path))}"
