"""A loop with a measured-only output (the reactor's conversion c, `tracked = false`) through
`simulate` and every export: c goes plant -> controller, only the tracked temperature has a
reference."""

import subprocess
import zipfile

import pytest

from generator import simulate
from generator.interop.exports import export_loop
from generator.workflow import build_fmus

REFERENCE = "step:1.0499:1.4:2"


@pytest.fixture(scope="module")
def reactor_fmus(designs, tmp_path_factory):
    out = tmp_path_factory.mktemp("reactor_fmus")
    plant = designs.plant("reactor")
    build_fmus(plant, {"li2": designs.get("li2", "default", model="reactor", check=False)}, out)
    return out


def _export(kind, folder, out):
    return export_loop(kind, fmus_dir=folder, model="reactor", design="li2", reference=REFERENCE,
                       disturbance=0.0, stop_time=5.0, step_size=1e-3, out=out)


def test_ssp_wires_the_measured_only_output_and_one_reference(reactor_fmus, tmp_path):
    path = _export("ssp", reactor_fmus, tmp_path / "loop.ssp")
    ssd = zipfile.ZipFile(path).read("SystemStructure.ssd").decode()
    assert 'startElement="plant" startConnector="c" endElement="controller" endConnector="c"' in ssd
    assert 'endConnector="r_T"' in ssd and 'Connector="r_c"' not in ssd


def test_container_and_mat_exports_are_written(reactor_fmus, tmp_path):
    assert _export("container", reactor_fmus, tmp_path / "loop.fmu").is_file()
    assert _export("mat", reactor_fmus, tmp_path / "k.mat").is_file()


@pytest.mark.needs_cc
def test_c_export_documents_the_zero_reference_and_compiles(reactor_fmus, tmp_path):
    folder = _export("c", reactor_fmus, tmp_path / "c")
    header = (folder / "reactor_li2.h").read_text()
    assert "0 for the measured-only c: not tracked" in header
    subprocess.run(["cc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-c", "reactor_li2.c", "-o",
                    str(tmp_path / "k.o")], cwd=folder, check=True)


def test_simulate_feeds_the_conversion_back_and_tracks_the_temperature(reactor_fmus, tmp_path):
    run = simulate(reactor_fmus / "reactor_plant.fmu", reactor_fmus / "reactor_li2_controller.fmu",
                   tmp_path / "run", reference=REFERENCE, disturbance=0.0, stop_time=12.0,
                   step_size=1e-3, progress=False)
    assert run.metrics["max_abs_e_last"] < 0.02 * (1.4 - 1.0499)
    # the sampled-data reference (r = 0 for c, as the controller reads it) agrees
    assert run.deviation["sampled_data"]["max_abs_dy"] < 1e-9
    header = (tmp_path / "run" / "trajectory.csv").read_text().split("\n")[0].split(",")
    assert list(run.columns) == header[1:]
    assert "r_T" in header and "r_c" not in header and "c" in header
