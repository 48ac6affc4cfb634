"""The co-simulation master (generator/cosim.py) on the generated Duffing FMUs.

Checked against the sampled-data reference (reference.py) with the same timing, which must agree
to 1e-7 m (the FMUs integrate exactly; the residue is the plant FMU's solver tolerance); mixed FMI
versions, Jacobi vs Gauss-Seidel, the convergence to the continuous reference, and every kind of
bad input. The plant, controllers and FMUs are the session's `artifacts` fixture (tests/conftest.py).
"""

from __future__ import annotations

import zipfile

import numpy as np
import pytest
from testkit import ROOT

from generator.errors import IncompleteSimulation, SimulationError
from generator.experiment.reference import compare, continuous_reference, sampled_data_reference
from generator.sim.closed_loop import closed_loop_connections, simulate_closed_loop
from generator.sim.fmi import inspect_fmu
from generator.sim.master import cosimulate
from generator.sim.plan import exchange_plan
from generator.sim.signals import Signal, parse_signal, time_grid

STEP = "step:0:0.3:5"


@pytest.fixture(scope="module")
def built(artifacts):
    """(plant, {design: RealizedController}, {name: FMU path}): the session's (tests/conftest.py)."""
    return artifacts


# ------------------------------------------------------------------------------------------
# signals and the time grid
# ------------------------------------------------------------------------------------------

def test_signal_descriptions():
    assert parse_signal("6")(np.array([0.0, 3.0])).tolist() == [6.0, 6.0]
    assert parse_signal("constant:-2.5")(1.0) == -2.5
    step = parse_signal(STEP)
    # the step is taken on the grid point t = 5 even when k*h rounds just below 5
    t = 1e-3 * np.arange(20001)
    assert t[5000] <= 5.0 and step(t[5000]) == 0.3 and step(t[4999]) == 0.0
    assert step.left_limit(5.0) == 0.0 and step.breakpoints(0, 20) == (5.0,)
    ramp = parse_signal("ramp:0:1:1:3")
    assert ramp(np.array([0.0, 1.0, 2.0, 3.0, 4.0])).tolist() == [0.0, 0.0, 0.5, 1.0, 1.0]
    sine = parse_signal("sine:2:0.5:1")
    assert abs(sine(0.5) - (1 + 2 * np.sin(np.pi * 0.5))) < 1e-15


def test_signal_csv_linear_hold_and_jump(tmp_path):
    f = tmp_path / "sig.csv"
    f.write_text("time,value\n0,0\n1,1\n1,5\n3,5\n")
    lin = parse_signal(f"csv:{f}")
    assert lin.interpolation == "linear"
    np.testing.assert_allclose(lin(np.array([-1.0, 0.5, 0.999, 1.0, 2.0, 9.0])),
                               [0, 0.5, 0.999, 5, 5, 5], atol=1e-12)
    assert lin.left_limit(1.0) == pytest.approx(1.0)
    hold = parse_signal(f"{f}:hold")
    np.testing.assert_allclose(hold(np.array([0.5, 0.999, 1.0, 2.5])), [0, 0, 5, 5])


@pytest.mark.parametrize("text, message", [
    ("pulse:1:2", "unknown signal"),
    ("step:0:1", "takes 3 numbers"),
    ("step:a:1:2", "must be numbers"),
    ("csv:/nonexistent/x.csv", "not found"),
])
def test_bad_signal(text, message):
    with pytest.raises(SimulationError, match=message):
        parse_signal(text, name="reference")


def test_bad_signal_csv(tmp_path):
    f = tmp_path / "bad.csv"
    f.write_text("0,1\n2,1\n1,3\n")
    with pytest.raises(SimulationError, match=r"bad.csv:3: time 1 decreases"):
        parse_signal(str(f))


def test_time_grid():
    g = time_grid(0.0, 1.0, 0.3)
    np.testing.assert_allclose(g, [0, 0.3, 0.6, 0.9, 1.0])
    g = time_grid(0.0, 20.0, 1e-3)
    assert len(g) == 20001 and g[-1] == pytest.approx(20.0, abs=1e-12)


# ------------------------------------------------------------------------------------------
# the exchange plan
# ------------------------------------------------------------------------------------------

def test_gauss_seidel_orders_direct_feedthrough(built):
    _, _, fmus = built
    comps = {"plant": inspect_fmu(fmus["plant2"], "plant"),
             "controller": inspect_fmu(fmus["li2_3"], "controller")}
    assert comps["controller"].variables["u"].depends_on == ("r", "y")
    assert comps["plant"].variables["y"].depends_on == ()
    sources = {"controller.y": "plant.y", "plant.u": "controller.u"}
    outputs = {"plant": ["y"], "controller": ["u", "rho"]}
    plan = exchange_plan(comps, sources, outputs, "gauss-seidel",
                         fed=["controller.r", "plant.d_in"])
    steps = [(type(op).__name__, op.instance, op.names) for op in plan]
    assert steps == [("GetOutputs", "plant", ("y",)), ("SetInputs", "controller", ("r", "y")),
                     ("GetOutputs", "controller", ("u", "rho")), ("SetInputs", "plant", ("u", "d_in"))]
    jac = exchange_plan(comps, sources, outputs, "jacobi", fed=["controller.r", "plant.d_in"])
    kinds = [type(op).__name__ for op in jac]
    assert kinds == ["GetOutputs", "GetOutputs", "SetInputs", "SetInputs"]     # every output read before any input set


def test_connections_by_name(built):
    _, _, fmus = built
    conns, refs, dists = closed_loop_connections(fmus["plant2"], fmus["l2_2"])
    assert sorted(conns) == [("controller.u", "plant.u"), ("plant.y", "controller.y")]
    assert refs == ["r"] and dists == ["d_in"]


# ------------------------------------------------------------------------------------------
# against the sampled-data reference
# ------------------------------------------------------------------------------------------

STOP = 7.0      # covers the step at 5 s and 2 s of the transient (the 20 s runs: test_experiment)


@pytest.mark.parametrize("design, dist", [("l2", 0.0), ("li2", 0.0), ("li2", 6.0)])
def test_matches_sampled_data_reference(built, design, dist):
    plant, controllers, fmus = built
    ref = sampled_data_reference(plant, controllers[design], reference=STEP, disturbance=dist,
                                 stop_time=STOP, step_size=1e-3)
    for v in (2, 3):
        res = simulate_closed_loop(fmus[f"plant{v}"], fmus[f"{design}_{v}"], reference=STEP,
                                   disturbance=dist, stop_time=STOP, step_size=1e-3)
        assert res.complete and res.fmi_versions == {"plant": f"{v}.0", "controller": f"{v}.0"}
        assert len(res.time) == 7001
        dev = compare(res, ref)
        assert dev.max_abs_dy <= 1e-7, (v, dev)
        assert dev.max_abs_du <= 1e-5 * max(1.0, np.max(np.abs(ref.u))), (v, dev)
        # the loop really moved: the step is tracked
        assert abs(res["plant.y"][-1] - 0.3) < 0.1
        np.testing.assert_allclose(res["controller.rho"], res["plant.y"] ** 2, rtol=1e-12,
                                   atol=1e-300)


def test_mixed_fmi_versions_give_the_same_loop(built):
    _, _, fmus = built
    runs = [simulate_closed_loop(fmus[p], fmus[c], reference=STEP, disturbance=6.0,
                                 stop_time=6.0, step_size=1e-3)
            for p, c in (("plant2", "li2_2"), ("plant3", "li2_2"), ("plant2", "li2_3"))]
    assert runs[1].fmi_versions == {"plant": "3.0", "controller": "2.0"}
    assert runs[2].fmi_versions == {"plant": "2.0", "controller": "3.0"}
    for r in runs[1:]:
        np.testing.assert_allclose(r["plant.y"], runs[0]["plant.y"], rtol=0, atol=1e-12)
        np.testing.assert_allclose(r["controller.u"], runs[0]["controller.u"], rtol=0, atol=1e-9)


def test_jacobi_matches_its_reference_and_differs_from_gauss_seidel(built):
    plant, controllers, fmus = built
    gs = simulate_closed_loop(fmus["plant2"], fmus["li2_3"], reference=STEP, disturbance=6.0,
                              stop_time=6.0, step_size=1e-3)
    jac = simulate_closed_loop(fmus["plant2"], fmus["li2_3"], reference=STEP, disturbance=6.0,
                               stop_time=6.0, step_size=1e-3, mode="jacobi")
    ref = sampled_data_reference(plant, controllers["li2"], reference=STEP, disturbance=6.0,
                                 stop_time=6.0, step_size=1e-3, timing="jacobi")
    agreement = compare(jac, ref).max_abs_dy
    assert agreement <= 1e-7
    # one step of delay on the feedthrough D e: a small but real difference, far above the
    # agreement of the run with its own reference (3e-8 m against ~1e-14 m, measured)
    diff = np.max(np.abs(jac["plant.y"] - gs["plant.y"]))
    assert max(1e3 * agreement, 1e-10) < diff < 1e-2, (diff, agreement)
    # Jacobi reads u before the new inputs: at t_k it equals C x_k + D e_{k-1}, so the step in r
    # at 5 s reaches u one step later than in Gauss-Seidel
    k5 = int(np.searchsorted(gs.time, 5.0 - 1e-9))
    assert gs["controller.u"][k5] != gs["controller.u"][k5 - 1]
    assert jac["controller.u"][k5] == pytest.approx(jac["controller.u"][k5 - 1], abs=1e-3)


def test_deviation_from_continuous_reference_falls_with_the_step(built):
    plant, controllers, fmus = built
    stop = 7.0
    devs = []
    cont = None
    for h in (1e-2, 1e-3, 1e-4):
        res = simulate_closed_loop(fmus["plant3"], fmus["li2_3"], reference=STEP,
                                   disturbance=6.0, stop_time=stop, step_size=h,
                                   record_interval=1e-2)
        assert len(res.time) == 701
        if cont is None:
            cont = continuous_reference(plant, controllers["li2"], reference=STEP,
                                        disturbance=6.0, stop_time=stop, t_eval=res.time)
        devs.append(compare(res, cont).max_abs_dy)
    assert devs[0] > 5 * devs[1] > 25 * devs[2], devs      # first order in h
    assert devs[2] <= 1e-3, devs


def test_record_interval_and_progress(built, capsys):
    _, _, fmus = built
    res = simulate_closed_loop(fmus["plant2"], fmus["l2_2"], reference=STEP, stop_time=1.0,
                               step_size=1e-3, record_interval=0.1, progress=True)
    np.testing.assert_allclose(res.time, np.arange(11) * 0.1, atol=1e-12)
    assert "100.0%" in capsys.readouterr().err
    assert res.final == {"controller.rho_clipped": 0.0}


def test_csv_reference_drives_the_loop(built, tmp_path):
    _, _, fmus = built
    f = tmp_path / "r.csv"
    f.write_text("time,value\n0,0\n0.5,0\n0.5,0.2\n2,0.2\n")
    res = simulate_closed_loop(fmus["plant2"], fmus["li2_2"], reference=f"csv:{f}:hold",
                               stop_time=1.0, step_size=1e-3)
    r = res["controller.r"]
    assert r[499] == 0.0 and r[500] == 0.2 and res["plant.y"][-1] > 0.01


# ------------------------------------------------------------------------------------------
# bad input: one clear SimulationError each
# ------------------------------------------------------------------------------------------

def _loop(fmus, **kw):
    args = dict(reference=STEP, stop_time=0.1, step_size=1e-3)
    args.update(kw)
    return simulate_closed_loop(fmus.pop("plant"), fmus.pop("controller"), **args)


def test_missing_fmu(built, tmp_path):
    _, _, fmus = built
    with pytest.raises(SimulationError, match=r"plant: FMU '.*nope.fmu' not found"):
        _loop({"plant": tmp_path / "nope.fmu", "controller": fmus["li2_2"]})


def test_incompatible_fmus(built, tmp_path):
    _, _, fmus = built
    junk = tmp_path / "junk.fmu"
    junk.write_text("not a zip")
    with pytest.raises(SimulationError, match="not a readable FMU"):
        _loop({"plant": fmus["plant2"], "controller": junk})
    # an FMU without a binary for this platform
    nobin = tmp_path / "nobin.fmu"
    with zipfile.ZipFile(fmus["plant2"]) as src, zipfile.ZipFile(nobin, "w") as dst:
        for item in src.infolist():
            if not item.filename.startswith("binaries/"):
                dst.writestr(item, src.read(item))
    with pytest.raises(SimulationError, match="has no binary for"):
        _loop({"plant": nobin, "controller": fmus["li2_2"]})
    # an FMI 1.0 model description
    old = tmp_path / "fmi1.fmu"
    with zipfile.ZipFile(fmus["plant2"]) as src, zipfile.ZipFile(old, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "modelDescription.xml":
                data = data.replace(b'fmiVersion="2.0"', b'fmiVersion="1.0"')
            dst.writestr(item, data)
    with pytest.raises(SimulationError, match="is FMI 1.0; only FMI 2.0 and 3.0"):
        _loop({"plant": old, "controller": fmus["li2_2"]})
    # two plants do not form a loop
    with pytest.raises(SimulationError, match="do not form a loop"):
        _loop({"plant": fmus["plant2"], "controller": fmus["plant3"]})


def test_connection_to_unknown_variable(built):
    _, _, fmus = built
    with pytest.raises(SimulationError, match=r"connection plant.yy -> controller.y: 'plant' "
                                              r".* has no variable 'yy' .*outputs: y, x1, x2"):
        cosimulate({"plant": fmus["plant2"], "controller": fmus["li2_2"]},
                   [("plant.yy", "controller.y")], stop_time=1, step_size=1e-3)
    with pytest.raises(SimulationError, match="unknown instance 'ctrl'"):
        cosimulate({"plant": fmus["plant2"], "controller": fmus["li2_2"]},
                   [("plant.y", "ctrl.y")], stop_time=1, step_size=1e-3)
    with pytest.raises(SimulationError, match="'controller.r' is an input, not an output"):
        cosimulate({"plant": fmus["plant2"], "controller": fmus["li2_2"]},
                   [("controller.r", "plant.u")], stop_time=1, step_size=1e-3)


def test_algebraic_loop(built):
    _, _, fmus = built
    loop = [("a.y", "b.u"), ("b.y", "a.u")]          # two gains y = k u: y depends on y
    with pytest.raises(SimulationError, match=r"algebraic loop .*: (a.y -> b.u -> b.y -> a.u -> "
                                              r"a.y|b.y -> a.u -> a.y -> b.u -> b.y)"):
        cosimulate({"a": fmus["gain2"], "b": fmus["gain3"]}, loop, stop_time=1, step_size=1e-3)
    # Jacobi breaks the loop with a one-step delay: it runs
    res = cosimulate({"a": fmus["gain2"], "b": fmus["gain3"]}, loop, stop_time=0.01,
                     step_size=1e-3, mode="jacobi")
    assert res.complete


@pytest.mark.parametrize("step", [0.0, -1e-3, float("nan")])
def test_non_positive_step(built, step):
    _, _, fmus = built
    with pytest.raises(SimulationError, match="step size must be"):
        _loop({"plant": fmus["plant2"], "controller": fmus["li2_2"]}, step_size=step)


def test_bad_options(built):
    _, _, fmus = built
    with pytest.raises(SimulationError, match="unknown exchange mode 'seidel'"):
        _loop({"plant": fmus["plant2"], "controller": fmus["li2_2"]}, mode="seidel")
    with pytest.raises(SimulationError, match="multiple of the step size"):
        _loop({"plant": fmus["plant2"], "controller": fmus["li2_2"]}, record_interval=1.5e-3)
    with pytest.raises(SimulationError, match="stop time .* must be after"):
        _loop({"plant": fmus["plant2"], "controller": fmus["li2_2"]}, stop_time=0.0)


def test_failure_message_quotes_the_first_error_of_the_log():
    """The cause (a non-finite rho) comes first; the later errors only say that the instance is
    in the error state, which told a user nothing."""
    from generator.sim.master import last_log

    log = ["[OK] fmi2Instantiate: c", "[WARNING] clipped",
           "[ERROR] logStatusError: the scheduling map gives a non-finite rho",
           "[ERROR] logStatusError: fmi2GetReal: cannot evaluate q; the instance is in the error state"]
    assert last_log(log) == " (FMU log: [ERROR] logStatusError: the scheduling map gives a non-finite rho)"
    assert last_log(log[:2]) == " (FMU log: [WARNING] clipped)" and last_log([]) == ""


@pytest.mark.parametrize("v", [2, 3])
def test_fmu_error_mid_run_keeps_the_partial_trajectory(built, v):
    _, _, fmus = built
    # a softening spring (k2 < 0) with 6 N escapes in finite time: the plant's solver fails
    with pytest.raises(IncompleteSimulation, match=r"plant failed at t = 0\.97\d* s: fmi[23]DoStep "
                                                   r"failed .*FMU log: \[ERROR\].*tolerance") as err:
        simulate_closed_loop(fmus[f"plant{v}"], fmus[f"li2_{v}"], reference=STEP,
                             disturbance=6.0, stop_time=2.0, step_size=1e-3,
                             parameters={"plant.k2": -50.0})
    part = err.value.partial
    assert not part.complete and part.error == str(err.value)
    assert 900 < len(part.time) < 1000 and part.time[-1] == pytest.approx(0.975, abs=2e-3)
    assert part.steps_done == len(part.time) - 1
    assert np.all(np.isfinite(part["plant.y"]))
    # every instance was freed: the same FMUs run again in this process
    res = simulate_closed_loop(fmus[f"plant{v}"], fmus[f"li2_{v}"], reference=STEP,
                               stop_time=0.05, step_size=1e-3)
    assert res.complete


def test_signal_on_connected_or_unknown_input(built):
    _, _, fmus = built
    both = {"plant": fmus["plant2"], "controller": fmus["li2_2"]}
    conns = [("plant.y", "controller.y"), ("controller.u", "plant.u")]
    with pytest.raises(SimulationError, match="already driven by plant.y"):
        cosimulate(both, conns, signals={"controller.y": "1"}, stop_time=1, step_size=1e-3)
    with pytest.raises(SimulationError, match="has no variable 'ref'"):
        cosimulate(both, conns, signals={"controller.ref": "1"}, stop_time=1, step_size=1e-3)


def test_signal_kind_is_data():
    s = Signal("constant", (1.0,))
    assert s(0.0) == 1.0 and s.breakpoints(0, 1) == ()


def test_fmpy_default_logger_still_works_after_a_cosimulation(built):
    """fmpy keeps one global pointer to the Python logger; after our master ran, an FMU that logs
    through fmpy's default callbacks must not jump into a freed closure (it used to segfault).
    Run in a subprocess so that a crash fails this test instead of killing the session."""
    import subprocess
    import sys
    import textwrap
    _, _, fmus = built
    code = textwrap.dedent(f"""
        import fmpy, numpy as np
        from generator.sim.closed_loop import simulate_closed_loop
        simulate_closed_loop({str(fmus['plant2'])!r}, {str(fmus['l2_2'])!r}, reference="step:0:0.3:5",
                             disturbance=0.0, stop_time=0.05, step_size=1e-3)
        import gc; gc.collect()
        # y = 5 is outside P = [0, 2] for rho = y**2: the controller logs its clipping warning
        inputs = np.array([(0.0, 0.0, 5.0), (1.0, 0.0, 5.0)],
                          dtype=[("time", float), ("r", float), ("y", float)])
        res = fmpy.simulate_fmu({str(fmus['l2_2'])!r}, stop_time=0.01, step_size=1e-3, input=inputs)
        print("clipped", int(res["rho_clipped"][-1]))
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert int(proc.stdout.split("clipped")[-1]) > 0
