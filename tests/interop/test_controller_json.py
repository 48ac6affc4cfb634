"""The controller JSON (item 9): exact round-trip, the required fields, atomic writing."""

import json

import numpy as np
import pytest

from generator.errors import LpvFmuError
from generator.interop.controller_json import (
    controller_from_json,
    controller_to_json,
    load_controller_json,
    write_controller_json,
)
from generator.lpv.genplant import MATRIX_NAMES

REQUIRED = {"design", "preset", "gamma", "guarantee", "scheduling", "decision", "samples"}


@pytest.fixture(scope="module", params=["l2", "li2"])
def written(request, designs, tmp_path_factory):
    design = request.param
    inc, realized, report = designs.get(design, "default")
    path = tmp_path_factory.mktemp("json") / f"duffing_{design}_controller.json"
    write_controller_json(path, inc, designs.plant(), report.generalized_plant, report.verification)
    return path, inc, realized, report


def test_round_trip_reproduces_the_controller(written):
    path, inc, realized, _ = written
    inc2, realized2 = load_controller_json(path)
    assert inc2.design == inc.design and inc2.gamma == inc.gamma
    assert realized2.primal_form == realized.primal_form
    rng = np.random.default_rng(9)
    for rho in rng.uniform(inc.lower, inc.upper, size=(20, inc.n_rho)):
        for name, got, want in zip(("Ak", "Bk", "Ck", "Dk"), inc2.matrices(rho), inc.matrices(rho)):
            assert np.abs(got - want).max() <= 1e-12 * max(np.abs(want).max(), 1.0), name
        for got, want in zip(realized2.state_space(rho), realized.state_space(rho)):
            assert np.abs(got - want).max() <= 1e-12 * max(np.abs(want).max(), 1.0)
    assert [str(m) for m in inc2.scheduling_maps] == [str(m) for m in inc.scheduling_maps]
    np.testing.assert_array_equal(inc2.lower, inc.lower)
    np.testing.assert_array_equal(inc2.upper, inc.upper)


def test_required_fields_and_samples(written):
    path, inc, _, report = written
    data = json.loads(path.read_text())
    assert REQUIRED <= set(data)
    assert data["design"] == inc.design.name and data["preset"] == "default"
    assert data["gamma"] == inc.gamma and data["guarantee"] == inc.guarantee.text()
    assert data["guarantee_record"] == inc.guarantee.to_json()
    sch = data["scheduling"]
    assert sch["names"] == ["rho"] and sch["maps"] == ["y**2"]
    assert sch["lower"] == [0.0] and sch["upper"] == [2.0]
    assert "(I - Y(rho) X(rho))^-1" in data["decision"]["formula"]
    assert data["verification"]["passed"] is True
    gp = report.generalized_plant
    samples = data["samples"]
    assert len(samples) == report.verification.points == 41
    for sample in samples:
        assert set(sample) == {"rho", "plant", "controller"}
        assert set(sample["plant"]) == set(MATRIX_NAMES)
        assert set(sample["controller"]) == {"Ak", "Bk", "Ck", "Dk"}
        rho = np.array(sample["rho"])
        P = gp.at(rho)
        for name in MATRIX_NAMES:
            np.testing.assert_array_equal(np.array(sample["plant"][name]).reshape(P[name].shape),
                                          P[name])
        for name, want in zip(("Ak", "Bk", "Ck", "Dk"), inc.matrices(rho)):
            np.testing.assert_array_equal(np.array(sample["controller"][name]), want)
    assert [s["rho"] for s in samples] == np.linspace(0, 2, 41).reshape(-1, 1).tolist()


def test_realization_form_is_documented(written):
    path, inc, _, _ = written
    data = json.loads(path.read_text())
    assert data["realization"]["form"] == ("primal" if inc.design.name == "li2" else "incremental")


def test_writing_is_atomic(written, designs, tmp_path, monkeypatch):
    """A failure while writing leaves neither a partial file nor a temporary one."""
    _, inc, _, report = written
    target = tmp_path / "out" / "c.json"

    def broken_dump(*args, **kwargs):
        raise RuntimeError("disk full")
    monkeypatch.setattr(json, "dump", broken_dump)
    with pytest.raises(RuntimeError):
        write_controller_json(target, inc, designs.plant(), report.generalized_plant, None)
    # nothing at all: not even the folder atomic_output created for it
    assert not target.parent.exists()


def test_not_a_controller_json_is_one_clear_error(tmp_path, written):
    bad = tmp_path / "bad.json"
    bad.write_text("{ not json")
    with pytest.raises(LpvFmuError, match=r"bad\.json:1: invalid JSON"):
        load_controller_json(bad)
    path = written[0]
    data = json.loads(path.read_text())
    del data["decision"]["X"]
    with pytest.raises(LpvFmuError, match="not a controller JSON of lpvfmu"):
        controller_from_json(data, source="x.json")
    data = json.loads(path.read_text())
    data["format"] = 99
    with pytest.raises(LpvFmuError, match="unsupported controller JSON format 99"):
        controller_from_json(data)
    with pytest.raises(LpvFmuError, match="cannot read"):
        load_controller_json(tmp_path / "missing.json")


def test_to_json_without_verification(designs):
    inc, _, report = designs.get("l2", "default")
    data = controller_to_json(inc, designs.plant(), report.generalized_plant, None)
    assert data["verification"] is None and len(data["samples"]) == 41
    json.dumps(data)      # plain JSON types only
