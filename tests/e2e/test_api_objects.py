"""The public objects (generator/api.py, Plant): frozen controllers against python-control,
closed loops against the verification's gamma, the plant's Jacobian, short reprs, a run's
result as arrays, a DataFrame and a figure."""

from __future__ import annotations

import numpy as np
import pytest

import generator as lpv
from generator.api import Controller
from generator.errors import OptionError
from generator.synthesis.hinf import hinf_norm

#: a one-screen repr: at most this many lines, each at most this wide
REPR_LINES, REPR_WIDTH = 15, 100
#: frequencies of the comparisons (rad/s): the band the verification checks K = dK on
OMEGA = np.logspace(-2, 4, 61)


@pytest.fixture(scope="module")
def controllers(designs):
    """Every design the built-in Duffing declares, verified, as the public objects."""
    plant = designs.plant()
    return {d: Controller(plant, *designs.get(d)) for d in plant.designs}


@pytest.fixture(scope="module")
def sampled(designs):
    """li2 synthesized for the sampled-data loop at h = 10 ms (discrete time)."""
    return lpv.design_controller(designs.plant(), "li2", sampled=True, step_size=0.01)


def _response(A, B, C, D, s):
    """C (sI - A)^-1 B + D at each complex s, ours: no python-control."""
    n = A.shape[0]
    return np.array([C @ np.linalg.solve(z * np.eye(n) - A, B) + D for z in s])


def _rhos(ctrl):
    (lo, hi), = ctrl.scheduling.values()
    return np.linspace(lo, hi, 3)


def test_plant_declares_its_designs_and_the_readme_loop_covers_them(designs):
    plant = designs.plant("pendulum")
    assert list(plant.designs) == ["l2", "li2"]     # what pendulum.toml declares
    # each declared design with its own scheduling map and range
    assert "design l2" in repr(plant) and "rho = sinc(y) in [0.664997, 1]" in repr(plant)
    assert "rho = cos(y) in [0.0707372, 1]" in repr(plant)


def test_the_jacobian_is_the_plants_own(duffing):
    """A = df/dx, B = df/du, C = dh2/dx at a point, against central differences of f."""
    x0, u0 = np.array([0.3, -0.2]), np.array([1.5])
    A, B, C, D = duffing.jacobian(x0, u0)
    import sympy as sp
    f = sp.lambdify(duffing.x + duffing.u, duffing.f, "numpy")
    eps = 1e-6

    def fx(x, u):
        return np.asarray(f(*x, *u), float).reshape(-1)
    A_fd = np.column_stack([(fx(x0 + eps * e, u0) - fx(x0 - eps * e, u0)) / (2 * eps)
                            for e in np.eye(2)])
    B_fd = ((fx(x0, u0 + eps) - fx(x0, u0 - eps)) / (2 * eps))[:, None]
    np.testing.assert_allclose(A, A_fd, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(B, B_fd, rtol=1e-8, atol=1e-8)
    np.testing.assert_array_equal(C, [[1.0, 0.0]])
    assert D.shape == (1, 1) and not D.any()
    # k1 + 3 k2 x1^2 at x1 = 0.3: the hardening spring's stiffness
    assert A[1, 0] == pytest.approx(-(0.5 + 3 * 5.0 * 0.09), rel=1e-12)
    by_name = duffing.jacobian({"x1": 0.3, "x2": -0.2}, {"u": 1.5})
    np.testing.assert_array_equal(by_name.A, A)


@pytest.mark.parametrize("x, u", [([0.0], [0.0]), ([0.0, float("nan")], [0.0]),
                                  ({"x1": 0.0}, [0.0]), ([0.0, 0.0], {"v": 1.0})])
def test_a_bad_point_of_the_jacobian_names_the_argument(duffing, x, u):
    with pytest.raises(OptionError, match=r"^(x|u)"):
        duffing.jacobian(x, u)


@pytest.mark.parametrize("design", ["l2", "li2", "li2x"])
def test_to_control_has_the_frequency_response_of_frozen(controllers, design):
    control = pytest.importorskip("control")
    ctrl = controllers[design]
    for rho in _rhos(ctrl):
        A, B, C, D = ctrl.frozen(rho)
        sys = ctrl.to_control(rho)
        assert isinstance(sys, control.StateSpace) and sys.dt == 0
        assert list(sys.input_labels) == list(ctrl.frozen(rho).inputs)
        assert list(sys.output_labels) == ["u"]
        ours = _response(A, B, C, D, 1j * OMEGA)
        theirs = np.moveaxis(np.atleast_3d(sys(1j * OMEGA)), -1, 0).reshape(ours.shape)
        np.testing.assert_allclose(theirs, ours, rtol=1e-9, atol=1e-12 * np.abs(ours).max())


def test_a_sampled_controller_is_discrete_at_its_step(sampled):
    control = pytest.importorskip("control")
    k = sampled.frozen(1.0)
    assert k.dt == pytest.approx(0.01)
    sys = sampled.to_control(1.0)
    assert sys.dt == pytest.approx(0.01) and control.isdtime(sys, strict=True)
    z = np.exp(1j * OMEGA[:30] * 0.01)
    ours = _response(*k, z)
    theirs = np.moveaxis(np.atleast_3d(sys(z)), -1, 0).reshape(ours.shape)
    np.testing.assert_allclose(theirs, ours, rtol=1e-9, atol=1e-12 * np.abs(ours).max())
    loop = sampled.closed_loop(1.0)
    assert np.abs(loop.poles).max() < 1.0          # the lifted loop is stable
    lifted = sampled.generalized_plant.to_control(1.0)
    assert lifted.dt == pytest.approx(0.01)
    theirs = lifted.lft(sys)
    np.testing.assert_allclose(np.sort_complex(theirs.poles()), np.sort_complex(loop.poles),
                               rtol=1e-7, atol=1e-9)


def test_a_sampled_controller_simulates_at_its_own_step(sampled, tmp_path):
    run = sampled.simulate(tmp_path / "out", stop_time=6.0)
    assert run.report["step_size"] == pytest.approx(0.01) and len(run.time) == 601
    assert run.deviation["sampled_data"]["max_abs_dy"] <= 1e-7
    assert run.metrics["step_height"] == pytest.approx(0.3)


@pytest.mark.parametrize("design", ["l2", "li2", "li2x"])
def test_closed_loop_is_the_lft_python_control_builds_and_gamma_bounds_it(controllers, design):
    pytest.importorskip("control")
    ctrl = controllers[design]
    for rho in _rhos(ctrl):
        loop = ctrl.closed_loop(rho)
        assert loop.inputs == ctrl.generalized_plant.w and loop.outputs == ctrl.generalized_plant.z
        # the verification's certificate, at this rho
        assert np.all(loop.poles.real < 0)
        assert hinf_norm(*loop)[0] <= ctrl.gamma * (1 + 1e-3)
        # python-control's own lower LFT of the generalized plant and the controller
        theirs = ctrl.generalized_plant.to_control(rho).lft(ctrl.to_control(rho))
        np.testing.assert_allclose(np.sort_complex(theirs.poles()), np.sort_complex(loop.poles),
                                   rtol=1e-7, atol=1e-9)
        ours = _response(*loop, 1j * OMEGA)
        got = np.moveaxis(np.atleast_3d(theirs(1j * OMEGA)), -1, 0).reshape(ours.shape)
        np.testing.assert_allclose(got, ours, rtol=1e-7, atol=1e-10 * np.abs(ours).max())


def test_the_generalized_plant_says_c2_is_minus_the_embeddings_c(controllers):
    gp = controllers["l2"].generalized_plant
    P = gp.frozen(1.0)
    # e = r - y: C2 is -C of the embedding on the plant's states, zero on the weights'
    n = len(controllers["l2"].plant.states)
    np.testing.assert_array_equal(P["C2"][:, :n], -np.array([[1.0, 0.0]]))
    assert not P["C2"][:, n:].any()
    assert gp.e == ("e",) and gp.w == ("r_y", "d_i_u") and gp.z == ("W1_e_y", "W2_u")
    assert "C2 = -C" in repr(gp)


def test_rho_outside_the_range_is_refused(controllers):
    with pytest.raises(OptionError, match=r"^rho \[2\.5\]: outside the scheduling range \[0, 2\]"):
        controllers["li2"].frozen(2.5)
    with pytest.raises(OptionError, match=r"^rho"):
        controllers["li2"].closed_loop([0.1, 0.2])


def _short(text: str) -> None:
    lines = text.splitlines()
    assert len(lines) <= REPR_LINES, text
    assert max(map(len, lines)) <= REPR_WIDTH, text


def test_every_object_prints_on_one_screen(controllers, sampled, designs):
    for plant in (designs.plant(), designs.plant("mass_chain")):
        _short(repr(plant))
        assert plant.name in plant._repr_html_()
    for ctrl in [*controllers.values(), sampled]:
        text = repr(ctrl)
        _short(text)
        _short(repr(ctrl.generalized_plant))
        # what a notebook user reaches from the controller prints on one screen too
        _short(repr(ctrl.verification))
        _short(repr(ctrl.report))
        assert repr(ctrl.verification).startswith(
            ("Verification", "Sampled-data verification")) and "passed" in repr(ctrl.report)
        assert all(c.state in ctrl.verification._repr_html_() for c in ctrl.verification.checks())
        rho = _rhos(ctrl)[1]
        for system in (ctrl.frozen(rho), ctrl.closed_loop(rho)):
            _short(repr(system))
            assert "poles" in system._repr_html_()
        assert f"{ctrl.gamma:.6g}" in text and ctrl.guarantee.kind in text
        page = ctrl._repr_html_()
        assert f"{ctrl.gamma:.6g}" in page and ctrl.guarantee.kind in page
        # the verification's verdicts, each check's state
        assert "passed" in page
        for check in ctrl.verification.checks()[:3]:
            assert check.state in page and check.name.split(" ")[0] in page


def test_an_unverified_controller_says_so(designs):
    ctrl = Controller(designs.plant(), *designs.get("l2", check=False))
    assert ctrl.verification is None
    _short(repr(ctrl))
    assert "not run (check=False)" in repr(ctrl) and "not verified" in repr(ctrl.report)


def test_a_simulation_as_arrays_a_dataframe_and_a_figure(controllers, tmp_path):
    run = controllers["li2"].simulate(tmp_path / "out", stop_time=8.0)
    assert run.report["complete"] and run.columns[:2] == ("r", "d_in")
    data = run.to_numpy()
    assert data.shape == (8001, 1 + len(run.columns))
    np.testing.assert_allclose(data[:, 0], np.linspace(0.0, 8.0, 8001), atol=1e-9)
    # the step of 0.3 at t = 5 is tracked: y near 0.3 at the end, u the control input
    assert run["r"][-1] == pytest.approx(0.3) and abs(run["y"][-1] - 0.3) < 0.1
    assert run.metrics["step_height"] == pytest.approx(0.3)
    assert run.deviation["sampled_data"]["max_abs_dy"] <= 1e-7
    _short(repr(run))
    assert "max_abs_e_last" in run._repr_html_()
    with pytest.raises(KeyError, match="no column 'v'"):
        run["v"]
    fig = run.plot()
    labels = [[line.get_label() for line in ax.get_lines()] for ax in fig.axes]
    assert labels == [["r", "y"], ["u"], ["rho"]]
    np.testing.assert_array_equal(fig.axes[0].get_lines()[1].get_ydata(), run["y"])
    again = lpv.Simulation.from_folder(run.folder)
    np.testing.assert_array_equal(again.to_numpy(), data)
    pd = pytest.importorskip("pandas")
    frame = run.to_pandas()
    assert isinstance(frame, pd.DataFrame) and list(frame.columns) == list(run.columns)
    np.testing.assert_array_equal(frame["u"].to_numpy(), run["u"])
    assert frame.index.name == "time" and frame.index[-1] == pytest.approx(8.0)


def test_build_fmu_and_export_c_write_what_the_cli_writes(controllers, tmp_path):
    ctrl = controllers["l2"]
    fmu = ctrl.build_fmu(tmp_path / "duffing_l2_controller.fmu")
    assert fmu.is_file() and fmu.with_suffix(".json").is_file()
    loaded, _ = lpv.load_controller_json(fmu.with_suffix(".json"))
    assert loaded.gamma == ctrl.gamma
    lib = ctrl.export_c(tmp_path / "c")
    assert sorted(p.name for p in lib.iterdir() if p.suffix in (".c", ".h")) == \
        ["duffing_l2.c", "duffing_l2.h", "duffing_l2_zoh.c", "duffing_l2_zoh.h", "main.c"]


def test_export_c_of_a_design_it_does_not_cover_is_refused_with_the_reason(controllers, tmp_path):
    from generator.errors import ExportError
    with pytest.raises(ExportError, match="scheduled output injection .* not supported by this export"):
        controllers["li2x"].export_c(tmp_path / "c")
    assert not (tmp_path / "c").exists()


def test_the_controller_unpacks_as_the_stage_triple(controllers):
    inc, realized, report = controllers["li2"]
    assert inc.gamma == controllers["li2"].gamma and report.verification.passed
    assert realized.incremental is inc
    assert controllers["li2"][1] is realized and len(controllers["li2"]) == 3
