"""The FMUs checked before they are used (interop/engine_c.check_fmus_at_rest): an export of a
loop whose controller binary is broken is one error naming the FMU, before anything is packed."""

from __future__ import annotations

import zipfile
from pathlib import Path

import pytest

from generator.cli import main

CONTROLLER = "duffing_li2_controller.fmu"


@pytest.fixture(scope="module")
def broken(designs, tmp_path_factory) -> Path:
    """A generate folder (li2, FMI 2) whose controller FMU's binary is a text file."""
    from generator.workflow import build_fmus
    out = tmp_path_factory.mktemp("checks") / "fmus"
    build_fmus(designs.plant(), {"li2": designs.get("li2")}, out)
    fmu = out / CONTROLLER
    with zipfile.ZipFile(fmu) as zf:
        entries = {n: zf.read(n) for n in zf.namelist()}
    binary = next(n for n in entries if n.startswith("binaries/"))
    entries[binary] = b"not a shared library\n"
    with zipfile.ZipFile(fmu, "w") as zf:
        for n, data in entries.items():
            zf.writestr(n, data)
    return out


@pytest.mark.parametrize("kind", ["ssp", "container"])
def test_an_export_of_a_broken_binary_is_one_error_naming_the_fmu(broken, tmp_path, capsys,
                                                                   kind):
    target = tmp_path / f"loop.{kind}"
    capsys.readouterr()
    code = main(["export", kind, "--fmus", str(broken), "--design", "li2", "--out", str(target)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("lpvfmu: error: "), err
    assert f"controller ({CONTROLLER})" in err[0] and "check before their runs" in err[0]
    assert not target.exists()
