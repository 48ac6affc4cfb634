"""The `--sampled` controller FMU (cores/controller_sampled.c.j2) runs the difference equation of
synthesis/sampled.py exactly: step for step equal to the Python controller, du = dK_rho(de) along
a trajectory where rho sweeps P, and a step other than the design's h is an error, not a crash."""

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from generator.fmu.build import build_controller_fmu

H = 1e-3
STEPS = 2000


@pytest.fixture(scope="module")
def sampled_fmu(designs, duffing, tmp_path_factory):
    inc, realized, _ = designs.get("li2", sampled=True, step_size=H, check=False)
    path = build_controller_fmu(realized, duffing, tmp_path_factory.mktemp("sampled") / "c.fmu",
                                fmi_version=2)
    return inc, realized, path


def _open(path):
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="c")
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    return fmu, vr, md


def _signals():
    t = np.arange(STEPS) * H
    onset = np.minimum(t / 0.3, 1.0) ** 2
    y = onset * (1.6 * np.sin(2.1 * t) + 0.3 * np.sin(5.3 * t))   # rho = y^2 sweeps [0, 2] and beyond
    r = 0.3 * onset * np.sin(1.1 * t)
    return r, y


def test_fmu_equals_the_python_controller_step_for_step(sampled_fmu):
    inc, realized, path = sampled_fmu
    r, y = _signals()
    fmu, vr, _ = _open(path)
    state = np.zeros(realized.n_states)
    worst, scale = 0.0, 0.0
    u_fmu = np.zeros(STEPS)
    for k in range(STEPS):
        fmu.setReal([vr["r"], vr["y"]], [float(r[k]), float(y[k])])
        u_fmu[k] = fmu.getReal([vr["u"]])[0]
        fmu.doStep(k * H, H)          # fmpy raises on an error status
        u_py, state = realized.step(state, np.array([r[k] - y[k]]), np.array([y[k] ** 2]))
        worst, scale = max(worst, abs(u_fmu[k] - u_py[0])), max(scale, abs(u_py[0]))
    clipped = fmu.getInteger([vr["rho_clipped"]])[0]
    fmu.terminate()
    fmu.freeInstance()
    assert worst <= 1e-12 * scale, worst / scale
    assert clipped > 0          # the trajectory leaves P too: the clipping path is covered


def test_fmu_velocity_identity_along_a_moving_rho(sampled_fmu):
    """du_n of the FMU = dK_rho_n(de_n) (the shift-form LPV system, computed here)."""
    inc, _, path = sampled_fmu
    r, y = _signals()
    fmu, vr, _ = _open(path)
    xk = np.zeros(inc.order)
    u_prev, e_prev, worst, scale = 0.0, 0.0, 0.0, 0.0
    for k in range(STEPS):
        fmu.setReal([vr["r"], vr["y"]], [float(r[k]), float(y[k])])
        u = fmu.getReal([vr["u"]])[0]
        fmu.doStep(k * H, H)
        A, B, C, D = inc.shift_matrices(np.array([y[k] ** 2]))
        de = np.array([r[k] - y[k] - e_prev])
        du = (C @ xk + D @ de)[0]
        xk = A @ xk + B @ de
        worst, scale = max(worst, abs((u - u_prev) - du)), max(scale, abs(du))
        u_prev, e_prev = u, r[k] - y[k]
    fmu.terminate()
    fmu.freeInstance()
    assert worst <= 1e-10 * scale, worst / scale


def test_a_different_step_is_an_error_status(sampled_fmu):
    _, _, path = sampled_fmu
    fmu, vr, md = _open(path)
    assert md.defaultExperiment.stepSize in ("0.001", "1e-3", 0.001) or \
        float(md.defaultExperiment.stepSize) == H
    with pytest.raises(Exception, match="fmi2DoStep|status"):
        fmu.doStep(0.0, 2 * H)
    fmu.freeInstance()


def test_description_says_sampled_and_claims_no_incremental_gain(sampled_fmu):
    _, _, path = sampled_fmu
    md = read_model_description(str(path))
    assert "sampled-data design at h = 0.001 s" in md.description
    assert "velocity gain on the one-step difference" in md.description
    assert "incremental" not in md.description.lower()


def test_fmi3_fmu_equals_the_python_controller(designs, duffing, tmp_path):
    from fmpy.fmi3 import FMU3Slave
    _, realized, _ = designs.get("li2", sampled=True, step_size=H, check=False)
    path = build_controller_fmu(realized, duffing, tmp_path / "c3.fmu", fmi_version=3)
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu = FMU3Slave(guid=md.guid, unzipDirectory=extract(str(path)),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="c")
    fmu.instantiate()
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    r, y = _signals()
    state, worst, scale = np.zeros(realized.n_states), 0.0, 0.0
    for k in range(STEPS // 2):
        fmu.setFloat64([vr["r"], vr["y"]], [float(r[k]), float(y[k])])
        u = fmu.getFloat64([vr["u"]])[0]
        fmu.doStep(k * H, H)
        u_py, state = realized.step(state, np.array([r[k] - y[k]]), np.array([y[k] ** 2]))
        worst, scale = max(worst, abs(u - u_py[0])), max(scale, abs(u_py[0]))
    fmu.terminate()
    fmu.freeInstance()
    assert worst <= 1e-12 * scale, worst / scale


def test_no_output_of_a_sampled_design_claims_an_incremental_gain(designs, duffing):
    """The CLI lines, the FMU's sources and description and the JSON of li2 / l2 --sampled
    (velocity_gain / l2_gain records) say nothing of an incremental gain."""
    import dataclasses
    import io
    import json
    import re

    from generator.cli import print_design
    from generator.fmu.controller_sources import generate_controller_sources
    from generator.interop.controller_json import controller_to_json
    from generator.synthesis.sampled import verify_sampled, with_sampled_verification

    claim = re.compile(r"incremental[\s_-]*(l2|l_?i2)?[\s_-]*(gain|stab|perform)|"
                       r"\bl_?i2[\s_-]*(gain|stab|perform)", re.IGNORECASE)
    for design in ("li2", "l2"):
        inc, realized, report = designs.get(design, sampled=True, step_size=H, check=False)
        ver = verify_sampled(report.generalized_plant, realized)
        inc, realized, ver = with_sampled_verification(inc, ver)
        assert inc.guarantee.kind != "incremental_gain" and inc.guarantee.step == H
        cli = io.StringIO()
        print_design(dataclasses.replace(report, verification=ver), inc, file=cli)
        files = generate_controller_sources(realized, duffing, fmi_version=2).files
        data = controller_to_json(inc, duffing, report.generalized_plant, ver)
        for where, text in {"CLI": cli.getvalue(), "modelDescription.xml": files["modelDescription.xml"],
                            "C": "\n".join(v for k, v in files.items() if k.endswith(".c")),
                            "JSON": json.dumps(data)}.items():
            assert not claim.search(text), (design, where, claim.search(text))
        assert "sampled-data loop at h = 1 ms" in cli.getvalue()
