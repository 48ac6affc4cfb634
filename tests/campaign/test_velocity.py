"""The velocity ratio (campaign/tasks.py): of an LTI loop it is the H-infinity norm for a sine at
the peak frequency; through the FMUs the time-shift pair's second run is the first delayed, bit
for bit (the master passes the same h to every doStep), so one run gives the pair; the smooth
class starts at rest."""

import numpy as np
import pytest
import scipy.signal

from generator.campaign.norms import PerformanceNorms
from generator.campaign.signals import SignalClass
from generator.campaign.tasks import Run, delayed, install_fmus, simulate, velocity_metrics
from generator.synthesis.hinf import hinf_norm


def test_velocity_ratio_of_an_lti_loop_is_its_hinf_norm_at_the_peak():
    # z = G r with G = w0^2 / (s^2 + 2 zeta w0 s + w0^2) as the "loop" (W1 on e = r, y = u = 0)
    w0, zeta, h = 5.0, 0.1, 1e-3
    a, b, c, d = scipy.signal.tf2ss([w0 ** 2], [1.0, 2 * zeta * w0, w0 ** 2])
    peak, w_peak = hinf_norm(a, b, c, d, rtol=1e-10)
    norms = PerformanceNorms.of([(a, b, c, d)], [(np.zeros((0, 0)), np.zeros((0, 1)),
                                                  np.zeros((1, 0)), np.zeros((1, 1)))],
                                np.zeros((1, 0)), h)
    t = h * np.arange(int(200 / h) + 1)
    onset = 0.5 * (1 - np.cos(np.pi * np.clip(t / 2.0, 0, 1)))
    r = (onset * np.sin(w_peak * t))[:, None]
    zeros = np.zeros_like(r)
    run = Run(r=r, d=np.zeros((len(t), 0)), y=zeros, u=zeros, complete=True)
    v = velocity_metrics(type("C", (), {"norms": norms})(), run, shifts=(1,))[1]
    assert v["ratio"] == pytest.approx(peak, rel=0.01)
    assert v["ratio_u_interpolated"] == pytest.approx(peak, rel=0.01)


@pytest.fixture(scope="module")
def any_rate_li2(tmp_path_factory, designs):
    """What `lpvfmu generate --design li2 --lyapunov constant --points vertices --no-check`
    writes (the plant FMU, the li2 controller's FMU and JSON), by the library call it makes,
    from the session's verified design (tests/campaign/test_campaign.py shares it)."""
    from generator.workflow import build_fmus
    out = tmp_path_factory.mktemp("velocity_fmus") / "fmus"
    designed = {"li2": designs.get("li2", "default", lyapunov="constant", points="vertices")}
    assert designed["li2"][2].verification.passed
    build_fmus(designs.plant(), designed, out)
    return out


@pytest.mark.slow
def test_time_shift_pair_is_the_first_run_delayed_bit_for_bit(any_rate_li2, tmp_path):
    from generator.campaign.inputs import load_inputs
    inp = load_inputs(model=None, fmus_dir=any_rate_li2, design="li2", stop_time=3.0,
                      step_size=1e-3)
    install_fmus(inp.files, tmp_path)
    cfg = inp.config
    x = cfg.signals.draw(np.random.default_rng(3))
    r, d = cfg.signals.smooth_samples(x, 11)
    assert np.all(r[0] == 0) and np.all(d[0] == 0)
    a = simulate(cfg, r, d)
    for k in (1, 20):
        b = simulate(cfg, delayed(r, k), delayed(d, k))
        assert a.complete and b.complete
        # bit for bit: every doStep gets the same h (sim.signals.step_sizes), and the absolute
        # time t_n enters neither FMU's arithmetic
        for name in ("y", "u"):
            first, second = delayed(getattr(a, name), k), getattr(b, name)
            assert np.abs(first).max() > 0 and np.array_equal(second, first), (k, name)
    v = velocity_metrics(cfg, a)
    assert set(v) == {1, 20} and all(np.isfinite(m["ratio"]) for m in v.values())


def test_smooth_class_starts_at_rest_and_is_c1():
    cls = SignalClass(stop_time=4.0, step_size=1e-3, reference_names=("r",), reference_max=(0.7,),
                      disturbance_names=("d_in",), disturbance_max=(7.5,))
    x = cls.draw(np.random.default_rng(0))
    r, d = cls.smooth_samples(x, 5)
    w = np.hstack([r, d])
    assert np.all(w[0] == 0) and np.all(np.abs(w[1]) < 1e-4 * max(1.0, np.abs(w).max()))
    slope = np.diff(w, axis=0) / 1e-3
    # no jump: the largest step of the slope is O(h) (C1), unlike a held step of the level
    assert np.abs(np.diff(slope, axis=0)).max() < 0.05 * max(1.0, np.abs(slope).max())


@pytest.mark.slow
def test_search_on_a_kind_the_design_does_not_guarantee_is_one_clear_error(any_rate_li2, tmp_path,
                                                                           capsys):
    from generator.cli import main
    out = tmp_path / "campaign"
    code = main(["campaign", "--fmus", str(any_rate_li2), "--design", "li2", "--pairs", "2",
                 "--search", "incremental", "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert "--search incremental" in err[0] and "not guaranteed by this realization" in err[0]
    assert not out.exists()
