"""The li2x controller JSON: written and read back exactly (the campaign and the exports rebuild
the controller from it)."""

import json

import numpy as np
import pytest

from generator.errors import LpvFmuError
from generator.interop.controller_json import (
    controller_from_json,
    load_controller_json,
    write_controller_json,
)


@pytest.mark.slow
def test_li2x_round_trip(designs, tmp_path):
    inc, realized, report = designs.get("li2x")
    path = write_controller_json(tmp_path / "duffing_li2x_controller.json", inc, designs.plant(),
                                 report.generalized_plant, report.verification)
    data = json.loads(path.read_text())
    assert data["realization"]["form"] == "injection" and data["design"] == "li2x"
    assert data["verification"]["passed"] is True
    assert data["injection"]["channels"][0]["antiderivative"] == "y**3/3"
    inc2, realized2 = load_controller_json(path)
    assert inc2.gamma == inc.gamma and realized2.kind == "injection"
    for rho in np.linspace(0.0, 2.0, 9).reshape(-1, 1):
        for got, want in zip(inc2.matrices(rho), inc.matrices(rho)):
            np.testing.assert_array_equal(got, want)
    for got, want in zip(realized2.gains(), realized.gains()):
        np.testing.assert_array_equal(got, want)
    for y in (-1.1, 0.0, 0.7):
        np.testing.assert_allclose(realized2.input_map([0.3], [y]), realized.input_map([0.3], [y]),
                                   rtol=1e-14)
    data["injection"]["Ak"][0][0] = float("nan")
    with pytest.raises(LpvFmuError, match="field 'injection': not finite"):
        controller_from_json(data, source="x.json")


def test_li2x_json_feeds_the_report(designs, tmp_path):
    """The report's frozen-rho loop functions and conditioning read a li2x JSON (its feedback
    part: the y channel of the two-degree-of-freedom controller)."""
    pytest.importorskip("control")
    from generator.report.frozen import analyse, conditioning

    inc, _, report = designs.get("li2x")
    path = write_controller_json(tmp_path / "c.json", inc, designs.plant(), report.generalized_plant,
                                 report.verification)
    data = json.loads(path.read_text())
    cond = conditioning(data)
    assert np.isfinite(cond["I - YX"]["cond"]) and cond["I - YX"]["cond"] >= 1.0
    frozen = analyse(data)
    # every frozen loop of the feedback part is stable (the verification's closed loops are)
    assert all(np.all(np.asarray(p).real < 0) for p in frozen.poles)


@pytest.mark.parametrize("kind", ["mat", "c"])
def test_li2x_unsupported_exports_are_one_clear_error(kind, tmp_path, capsys):
    from generator.cli import main
    rc = main(["export", kind, "--fmus", str(tmp_path), "--design", "li2x", "--out",
               str(tmp_path / "out")])
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and "Traceback" not in out + err, err
    assert f"export '{kind}': the li2x controller" in lines[0]
    assert not (tmp_path / "out").exists()
