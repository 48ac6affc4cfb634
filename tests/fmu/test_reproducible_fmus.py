"""Reproducible FMUs (issue 15): an artefact depends only on its inputs. The same model file in
two folders gives byte-identical FMUs; no generated file names a folder of the build machine
(the model file is named by its file name; its identity is Plant.sha256); the header names the
module that generated the file.
"""

from __future__ import annotations

import shutil
import zipfile
from pathlib import Path

from generator.cli import main

ROOT = Path(__file__).resolve().parents[2]


def test_the_same_model_file_in_two_folders_gives_byte_identical_fmus(tmp_path, monkeypatch,
                                                                      capsys):
    outs = []
    for i, folder in enumerate((tmp_path / "first" / "deep" / "folder", tmp_path / "second")):
        folder.mkdir(parents=True)
        shutil.copy(ROOT / "examples" / "pendulum.toml", folder / "pendulum.toml")
        monkeypatch.chdir(folder.parent if i == 0 else tmp_path)   # relative and absolute paths
        model = Path(folder.name) / "pendulum.toml" if i == 0 else folder / "pendulum.toml"
        out = tmp_path / f"out{i}"
        assert main(["generate", str(model), "--design", "l2", "--no-check", "--out", str(out)]) == 0
        outs.append(out)
    capsys.readouterr()
    fmus = sorted(p.name for p in outs[0].glob("*.fmu"))
    assert fmus == ["pendulum_l2_controller.fmu", "pendulum_plant.fmu"]
    for name in fmus:
        a, b = (o / name for o in outs)
        assert a.read_bytes() == b.read_bytes(), name          # the zip, timestamps included
        with zipfile.ZipFile(a) as zf:
            for entry in zf.namelist():
                data = zf.read(entry)
                assert str(tmp_path).encode() not in data and b"/first/" not in data, entry
            model_c = zf.read("sources/model.c").decode()
            md = zf.read("modelDescription.xml").decode()
        assert "Model file: pendulum.toml\n" in model_c
        module = "plant_sources" if "plant" in name else "controller_sources"
        assert f"(generator.fmu.{module}) -- do not edit" in model_c
        assert "generator.codegen" not in model_c
        assert 'model="pendulum" modelSha256="' in md
    for o in outs:          # the controller JSON names no folder either
        text = (o / "pendulum_l2_controller.json").read_text()
        assert str(tmp_path) not in text and '"source": "pendulum.toml"' in text
