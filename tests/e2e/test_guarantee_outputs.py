"""No output of a design whose guarantee record is not `incremental_gain` claims an incremental
gain: the CLI's lines, the controller FMU's modelDescription.xml (and C header), the controller
JSON and the .mat file are all checked, for every registered design. The claim pattern is shown
to match the record's own text of an `incremental_gain` record, so the check can fail."""

import io
import json
import re

import pytest

from generator.cli import print_design
from generator.designs import DESIGNS
from generator.fmu.controller_sources import generate_controller_sources
from generator.interop.controller_json import controller_to_json
from generator.interop.matexport import read_controller_mat, write_controller_mat
from generator.synthesis.guarantee import Guarantee

#: "incremental L2 gain", "incremental gain", "incremental L_i2-gain", "Li2 gain", "L_i2 stability"
CLAIM = re.compile(r"incremental[\s_-]*(l2|l_?i2|l_\{i2\})?[\s_-]*(gain|stab|perform)|"
                   r"\bl_?i2[\s_-]*(gain|stab|perform)", re.IGNORECASE)


def _strings(value):
    """Every string inside a nested JSON/.mat structure."""
    if isinstance(value, str):
        yield value
    elif isinstance(value, dict):
        for k, v in value.items():
            yield str(k)
            yield from _strings(v)
    elif isinstance(value, (list, tuple)):
        for v in value:
            yield from _strings(v)


def test_the_pattern_catches_an_incremental_claim():
    g = Guarantee(kind="incremental_gain", rate_scope="any")
    assert CLAIM.search(g.text())
    assert CLAIM.search("hence (paper Thm 1) incremental L2 gain of the nonlinear closed loop")
    assert not CLAIM.search(Guarantee(kind="velocity_gain", rate_scope="any").text())


@pytest.mark.slow
@pytest.mark.parametrize("design", [d for d, v in DESIGNS.items() if v.guarantee_kind != "incremental_gain"])
@pytest.mark.parametrize("options", [{}, {"lyapunov": "constant", "points": "vertices"}])
def test_no_output_claims_an_incremental_gain(designs, design, options, tmp_path):
    inc, realized, report = designs.get(design, **options)
    assert inc.guarantee.kind != "incremental_gain" and inc.guarantee.sampled is not None
    plant = designs.plant()
    cli = io.StringIO()
    print_design(report, inc, file=cli)
    sources = generate_controller_sources(realized, plant, fmi_version=2)
    data = controller_to_json(inc, plant, report.generalized_plant, report.verification)
    mat = read_controller_mat(write_controller_mat(tmp_path / "c.mat", inc, model=plant.name,
                                                   realized=realized))
    outputs = {"CLI": cli.getvalue(), "modelDescription.xml": sources.files["modelDescription.xml"],
               "C sources": "\n".join(v for k, v in sources.files.items() if k.endswith(".c")),
               "JSON": "\n".join(_strings(data)), ".mat": "\n".join(_strings(mat))}
    for where, text in outputs.items():
        found = CLAIM.search(text)
        assert found is None, f"{where} claims '{found.group(0)}'"
    # and each says what the record says
    assert inc.guarantee.text(with_sampled=False) in outputs["CLI"]
    assert json.dumps(inc.guarantee.text())[1:-1] in json.dumps(data)
    assert data["guarantee_record"]["kind"] == DESIGNS[design].guarantee_kind
    assert mat["guarantee_record"]["kind"] == DESIGNS[design].guarantee_kind
