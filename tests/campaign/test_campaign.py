"""Verification campaigns (generator/campaign/): the norms, the signal class, the inputs' checks,
and whole campaigns on a real Dask cluster (a `dask scheduler` and two `dask worker` processes
on 127.0.0.1), including a worker killed mid-campaign and every kind of bad input.

The FMUs are built once per module as `lpvfmu generate` builds them (Duffing, both designs,
`--lyapunov constant --points vertices`: the guarantee for any rate of rho)."""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import scipy.integrate
import scipy.signal
from testkit import ROOT

from generator.campaign.montecarlo import parse_parameter_ranges
from generator.campaign.norms import ExactFilterNorm, PerformanceNorms
from generator.campaign.report import GAMMA_RTOL
from generator.campaign.signals import SignalClass, random_pair
from generator.cli import main
from generator.errors import CampaignError
from generator.lpv.genplant import realize_weight
from generator.model import builtin_model

DASK = Path(sys.executable).with_name("dask") if Path(sys.executable).with_name("dask").is_file() \
    else Path(shutil.which("dask") or "dask")
ENV = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
       "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}


# ------------------------------------------------------------------------------------------
# fixtures: the FMUs, a Dask cluster of processes
# ------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def fmus(designs, tmp_path_factory) -> Path:
    """What `lpvfmu generate --lyapunov constant --points vertices --no-check` writes for the
    campaign (the plant FMU, both controllers' FMU and JSON), by the library calls it makes:
    the designs synthesized and verified once per session (tests/synthesis shares them)."""
    from generator.workflow import build_fmus
    out = tmp_path_factory.mktemp("campaign_fmus") / "fmus"
    designed = {d: designs.get(d, "default", lyapunov="constant", points="vertices") for d in ("l2", "li2")}
    assert all(report.verification.passed for _, _, report in designed.values())
    build_fmus(designs.plant(), designed, out)
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_port(port: int, timeout: float = 60.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=1):
                return
        except OSError:
            time.sleep(0.2)
    raise RuntimeError(f"nothing listens on port {port} after {timeout} s")


class Cluster:
    """`dask scheduler` and `dask worker` processes (no nanny: killing a worker's process
    loses the worker, nothing restarts it)."""

    def __init__(self, tmp: Path, n_workers: int = 2):
        self.port = _free_port()
        self.address = f"tcp://127.0.0.1:{self.port}"
        self.tmp = tmp
        self.logs = []
        self.scheduler = self._spawn("scheduler", [str(DASK), "scheduler", "--host", "127.0.0.1",
                                                   "--port", str(self.port), "--no-dashboard"])
        _wait_port(self.port)
        self.workers = [self._worker(i) for i in range(n_workers)]

    def _worker(self, i: int):
        return self._spawn(f"worker{i}", [
            str(DASK), "worker", self.address, "--nthreads", "1", "--nworkers", "1",
            "--no-nanny", "--no-dashboard", "--name", f"w{i}",
            "--local-directory", str(self.tmp / f"w{i}")])

    def revive(self) -> None:
        """Start again the workers an earlier test killed (the campaign waits for them)."""
        self.workers = [self._worker(i) if p.poll() is not None else p
                        for i, p in enumerate(self.workers)]

    def _spawn(self, name, cmd):
        log = open(self.tmp / f"{name}.log", "a")
        self.logs.append(log)
        return subprocess.Popen(cmd, env=ENV, stdout=log, stderr=subprocess.STDOUT,
                                cwd=self.tmp, start_new_session=True)

    def close(self):
        # the workers first, while their scheduler still answers: a worker stopped together
        # with it waits out its comm timeouts (20 s) before it exits
        for group in (self.workers, [self.scheduler]):
            for p in group:
                if p.poll() is None:
                    os.killpg(p.pid, signal.SIGTERM)
            for p in group:
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)
                    p.wait()
        for log in self.logs:
            log.close()


@pytest.fixture(scope="module")
def _module_cluster(tmp_path_factory):
    c = Cluster(tmp_path_factory.mktemp("cluster"))
    yield c
    c.close()


@pytest.fixture
def cluster(_module_cluster):
    """The module's cluster, shared by its tests: its three processes (each importing dask,
    the workers the campaign's modules at their first task) start once, not once per test.
    A worker killed by a test is started again for the next one."""
    _module_cluster.revive()
    return _module_cluster


def _read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


# ------------------------------------------------------------------------------------------
# norms
# ------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def weights():
    p = builtin_model()
    return realize_weight(p.wiring.W1[0]), realize_weight(p.wiring.W2[0])


@pytest.mark.slow
def test_exact_norm_of_piecewise_affine_input_matches_fine_simulation(weights):
    """W1 (near-integrator) on a piecewise-affine e: against lsim on a 400x finer grid."""
    h, n = 1e-3, 3000
    t = h * np.arange(n + 1)
    v = np.sin(3 * t) + (t > 1.0)
    exact = ExactFilterNorm.of(*weights[0], h).squared_norm(v[:-1], np.diff(v) / h)
    tf = np.linspace(0, n * h, 400 * n + 1)
    _, z, _ = scipy.signal.lsim(scipy.signal.StateSpace(*weights[0]), np.interp(tf, t, v), tf)
    assert exact == pytest.approx(scipy.integrate.trapezoid(z ** 2, tf), rel=1e-8)


def test_exact_norm_of_held_input_through_a_fast_weight(weights):
    """W2 (pole at -8e4 rad/s, 80 / h): the spikes after every step of a held input are
    integrated exactly (against quad on each interval of the closed-form solution)."""
    a, b, c, d = (np.atleast_2d(m) for m in weights[1])
    h = 1e-3
    v = np.array([1.0, -0.5, 2.0, 2.0, 0.0])
    exact = ExactFilterNorm.of(a, b, c, d, h).squared_norm(v)
    x, total = 0.0, 0.0
    al, bl, cl, dl = a[0, 0], b[0, 0], c[0, 0], d[0, 0]
    def state(tau, x0, vk):
        return np.exp(al * tau) * x0 + (np.exp(al * tau) - 1) / al * bl * vk

    for vk in v:
        total += scipy.integrate.quad(lambda tau, x0=x, vk=vk: (cl * state(tau, x0, vk)
                                                                 + dl * vk) ** 2,
                                      0, h, points=[1e-5, 1e-4], limit=200, epsabs=0,
                                      epsrel=1e-12)[0]
        x = state(h, x, vk)
    assert exact == pytest.approx(total, rel=1e-9)
    # the settled values (DC gain 0.01) miss the spikes, which are nearly all of it
    dc = dl + cl * bl / -al
    assert exact > 100 * h * np.sum((dc * v) ** 2)


def test_performance_norms_of_the_generalized_plant_wiring(weights):
    """||w|| sums r and d_i = d_in / W3 over the held steps; ||z|| adds W1 e and W2 u."""
    h = 1e-2
    norms = PerformanceNorms.of([weights[0]], [weights[1]], [[1 / 1.5]], h)
    r = np.full((101, 1), 0.3)
    d = np.full((101, 1), 6.0)
    assert norms.w_squared(r, d) == pytest.approx(1.0 * (0.3 ** 2 + 4.0 ** 2), rel=1e-12)
    y = np.zeros((101, 1))
    u = np.zeros((101, 1))
    w1 = ExactFilterNorm.of(*weights[0], h).squared_norm(np.full(100, 0.3), np.zeros(100))
    assert norms.z_squared(r, y, u) == pytest.approx(w1, rel=1e-12)
    assert norms.with_step(h / 2).h == h / 2


# ------------------------------------------------------------------------------------------
# the signal class
# ------------------------------------------------------------------------------------------

def _signal_class(T=10.0, h=1e-3) -> SignalClass:
    return SignalClass(stop_time=T, step_size=h, reference_names=("r",), reference_max=(0.7,),
                       disturbance_names=("d_in",), disturbance_max=(7.5,))


def test_signals_stay_within_their_bounds_and_pairs_are_reproducible():
    cls = _signal_class()
    for i in range(40):
        p = random_pair(cls, seed=3, index=i)
        (ra, da), (rb, db) = p.signals(cls)
        assert np.max(np.abs(ra)) <= 0.7 + 1e-12 and np.max(np.abs(da)) <= 7.5 + 1e-12
        if p.mode == "near":
            rp, dp = cls.samples(p.pert, p.pert_seed)
            np.testing.assert_allclose(rb - ra, p.eps * rp, atol=1e-15)
            np.testing.assert_allclose(db - da, p.eps * dp, atol=1e-14)
            assert 0.01 <= p.eps <= 0.3
        else:
            assert p.eps == 1.0
    # pair i does not depend on how many are drawn, and differs between seeds
    assert random_pair(cls, 3, 7) == random_pair(cls, 3, 7)
    assert random_pair(cls, 3, 7) != random_pair(cls, 4, 7)
    modes = {random_pair(cls, 0, i).mode for i in range(30)}
    assert modes == {"near", "independent"}


def test_steps_switch_on_the_grid_and_hold():
    cls = _signal_class(T=10.0, h=0.01)
    x = np.zeros(cls.size)
    lo = np.array(cls.bounds())[:, 0]
    x = np.maximum(x, lo)
    x[0], x[1], x[2], x[3] = 2.0, 0.3, 5.0, -0.2          # r: 0.3 at 2 s, -0.2 at 5 s
    r, d = cls.samples(x, 0)
    t = cls.grid
    assert r[t < 2.0 - 1e-9, 0].max() == 0.0 and r[200, 0] == 0.3 and r[499, 0] == 0.3
    assert r[500, 0] == -0.2 and np.all(d == 0)


@pytest.mark.slow
def test_default_reference_bound_keeps_rho_in_P(fmus):
    """rho = y^2 in P = [0, 2]: |y| <= sqrt(2); the default bound is half of it."""
    from generator.campaign.inputs import load_inputs, output_half_range

    (c,) = output_half_range(builtin_model(), builtin_model().designs["li2"], [0.0], [2.0])
    assert c == pytest.approx(math.sqrt(2), rel=0.011) and c <= math.sqrt(2)
    inp = load_inputs(model=None, fmus_dir=fmus, design="li2", stop_time=4.0, step_size=1e-3)
    assert inp.config.signals.reference_max[0] == pytest.approx(c / 2)
    assert inp.config.signals.disturbance_max[0] == pytest.approx(7.5)       # 5 |W3|
    assert inp.rate_scope == ("any", None) and inp.guarantee_kinds == ("velocity",)


# ------------------------------------------------------------------------------------------
# parameter ranges
# ------------------------------------------------------------------------------------------

NOMINAL = {"m": 1.0, "k1": 0.5, "k2": 5.0, "d": 0.2}


def test_parameter_ranges():
    rs = parse_parameter_ranges("m=±20%, k2=4:6 ,d=+-0.05, k1=+/-10%", NOMINAL)
    got = {r.name: (r.low, r.high) for r in rs}
    assert got["m"] == pytest.approx((0.8, 1.2)) and got["k2"] == (4.0, 6.0)
    assert got["d"] == pytest.approx((0.15, 0.25)) and got["k1"] == pytest.approx((0.45, 0.55))
    assert parse_parameter_ranges(None, NOMINAL) == ()
    assert parse_parameter_ranges(" ", NOMINAL) == ()


@pytest.mark.parametrize("text, message", [
    ("mass=±20%", "unknown parameter 'mass' (the plant's parameters: m, k1, k2, d)"),
    ("m=20%", "'m=20%' is not a range"),
    ("m=1.2:0.8", "'m=1.2:0.8' is not a range"),
    ("m=±0%", "'m=±0%' is not a range"),
    ("m=±abc", "'m=±abc' is not a range"),
    ("m=1:inf", "'m=1:inf' is not a range"),
    ("m", "'m' is not NAME=RANGE"),
    ("m=±1%,m=±2%", "parameter 'm' given twice"),
])
def test_parameter_ranges_refused(text, message):
    with pytest.raises(CampaignError, match="^parameters: ") as err:
        parse_parameter_ranges(text, NOMINAL)
    assert err.value.field == "parameters" and message in str(err.value)   # the CLI: --parameters


# ------------------------------------------------------------------------------------------
# model / FMU mismatch
# ------------------------------------------------------------------------------------------

@pytest.mark.slow
def test_model_with_other_numbers_is_refused(fmus, tmp_path):
    text = (ROOT / "generator" / "model" / "duffing.toml").read_text()
    assert "k2 = 5.0" in text
    changed = tmp_path / "duffing_k2.toml"
    changed.write_text(text.replace("k2 = 5.0", "k2 = 6.0"))
    from generator.campaign.inputs import load_inputs
    with pytest.raises(CampaignError, match="synthesized for another 'duffing' model.*regenerate"):
        load_inputs(model=changed, fmus_dir=fmus, design="li2", stop_time=4.0, step_size=1e-3)
    renamed = tmp_path / "other.toml"
    renamed.write_text(text.replace('name = "duffing"', 'name = "other"'))
    with pytest.raises(CampaignError, match="no other_plant.fmu .* for model 'other'"):
        load_inputs(model=renamed, fmus_dir=fmus, design="li2", stop_time=4.0, step_size=1e-3)


@pytest.mark.slow
def test_swapped_files_are_refused(fmus, tmp_path):
    from generator.campaign.inputs import load_inputs
    mixed = tmp_path / "mixed"
    shutil.copytree(fmus, mixed)
    shutil.copy(fmus / "duffing_l2_controller.json", mixed / "duffing_li2_controller.json")
    with pytest.raises(CampaignError, match="design 'l2', not 'li2'"):
        load_inputs(model=None, fmus_dir=mixed, design="li2", stop_time=4.0, step_size=1e-3)
    shutil.copy(fmus / "duffing_li2_controller.json", mixed / "duffing_li2_controller.json")
    shutil.copy(fmus / "duffing_l2_controller.fmu", mixed / "duffing_li2_controller.fmu")
    with pytest.raises(CampaignError, match="FMU of 'duffing_l2_controller', not of "
                                            "duffing_li2_controller"):
        load_inputs(model=None, fmus_dir=mixed, design="li2", stop_time=4.0, step_size=1e-3)


# ------------------------------------------------------------------------------------------
# campaigns on a real cluster
# ------------------------------------------------------------------------------------------

def _assert_exit_code_is_the_verdict(code, s, rows):
    """The exit code says the verdict (1: a measured ratio exceeds the bound that applies to it,
    else 0), and the verdict is the campaign's own numbers, each ratio of the guaranteed kind
    against its bound (issue 16): u interpolated (the continuous-time loop) against gamma, u
    held at frozen rho against the sampled-data norm at the campaign's step (1 % tolerance)."""
    v = s["verdict"]
    assert v["guarantee_tested"] and v["passed"] is not None    # li2, constant Lyapunov: any rate
    assert code == (1 if v["passed"] is False else 0), (code, v["text"])
    (kind,) = s["guarantee_kinds"]
    covered = [r for r in rows if r["kind"] == kind and r["guarantee_applies"] == "true"
               and r["complete"] == "true"]
    interp = [float(r["ratio_u_interpolated"]) for r in covered
              if math.isfinite(float(r["ratio_u_interpolated"] or "nan"))]
    search = s.get("search") or {}
    if search.get("kind") == kind and search.get("best_rho_in_P") \
            and search.get("best_ratio_u_interpolated") is not None:
        interp.append(search["best_ratio_u_interpolated"])
    assert interp, "no run that the guarantee covers"
    assert v[f"max_{kind}_ratio_u_interpolated"] == pytest.approx(max(interp), rel=1e-12)
    ok = max(interp) <= s["gamma"] * (1 + GAMMA_RTOL)
    held_frozen = v[f"max_{kind}_ratio_held_frozen_rho"]     # None: no run kept rho frozen
    if held_frozen is not None:
        frozen = [float(r["ratio"]) for r in rows if r["kind"] == kind and r["complete"] == "true"
                  and r["rho_in_P"] == "true"]
        assert held_frozen in frozen or held_frozen == search.get("best_ratio_held")
        ok = ok and held_frozen <= s["sampled_data_norm"]["max"] * (1 + GAMMA_RTOL)
    assert v["respects_gamma"] == ok, (max(interp), v)
    assert v["passed"] == v["respects_gamma"]
    assert "respects the bound that applies" in v["text"] if v["passed"] else "EXCEEDS" in v["text"]


def _campaign_args(fmus, out, *extra):
    return ["campaign", "--fmus", str(fmus), "--design", "li2", "--stop-time", "4",
            "--no-progress", "--out", str(out), *extra]


@pytest.mark.slow
def test_campaign_through_an_existing_scheduler(fmus, cluster, tmp_path, capsys):
    """A small campaign through --scheduler: the files with the named fields, ratios that
    respect gamma (with u interpolated between samples: no ZOH staircase in W2 u), and a rerun
    that reads every result back from the cache."""
    out = tmp_path / "camp"
    code = main(_campaign_args(fmus, out, "--pairs", "6", "--scheduler", cluster.address,
                               "--workers", "2"))
    printed = capsys.readouterr().out
    assert code in (0, 1), printed
    rows = _read_csv(out / "campaign.csv")
    assert [r["kind"] for r in rows].count("gain") == 12
    assert [r["kind"] for r in rows].count("incremental") == 6
    assert [r["kind"] for r in rows].count("velocity") == 12        # shifts k = 1, 20 per pair
    for col in ("kind", "ratio", "rho_in_P", "seed", "noise_seed", "r_step1_time", "d_in_offset",
                "norm_z", "norm_w", "max_rho"):
        assert col in rows[0]
    s = json.loads((out / "summary.json").read_text())
    gamma = s["gamma"]
    assert s["guarantee"].startswith("velocity gain <= gamma")
    for kind in ("gain", "incremental"):
        k = s["kinds"][kind]
        assert {"max_ratio_rho_in_P", "max_ratio_all", "count", "count_rho_in_P",
                "worst_rho_in_P"} <= set(k)
    assert s["engine"]["kind"] == "cluster" and s["engine"]["workers"] == 2
    assert s["engine"]["tasks_computed"] >= 6 and s["wall_time"]["total"] > 0
    assert s["verdict"]["text"] in printed
    inside = [r for r in rows if r["rho_in_P"] == "true"]
    assert inside, "the signal class must let rho stay in P"
    # the guarantee (any rate of rho, a velocity gain): the interpolated velocity ratio inside P
    assert s["verdict"]["not_guaranteed"]["incremental"].endswith("(velocity_gain)")
    for r in (r for r in inside if r["kind"] == "velocity"):
        assert float(r["ratio_u_interpolated"]) <= gamma * 1.01, r
    for png in ("ratio_distribution.png", "worst_case.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    # the rerun resumes: every task from DIR/tasks, the same numbers
    before = (out / "campaign.csv").read_text()
    assert main(_campaign_args(fmus, out, "--pairs", "6", "--scheduler", cluster.address)) == code
    s2 = json.loads((out / "summary.json").read_text())
    first = s["engine"]["tasks_computed"] + s["engine"]["tasks_cached"]
    assert s2["engine"]["tasks_computed"] == 0 and s2["engine"]["tasks_cached"] == first
    assert (out / "campaign.csv").read_text() == before


def _workers_of(tasks: Path) -> set[str]:
    found = set()
    for f in tasks.glob("pair-*.json"):
        try:
            found.add(json.loads(f.read_text())["worker"])
        except (ValueError, KeyError):          # being written
            pass
    return found


@pytest.mark.slow
def test_worker_killed_mid_campaign(fmus, cluster, tmp_path):
    """SIGKILL one of the two workers while the campaign runs: its tasks rerun on the other,
    every pair's result is there exactly once and equals a run without any failure."""
    out = tmp_path / "camp"
    pairs = 16
    proc = subprocess.Popen(
        [sys.executable, "-m", "generator", *_campaign_args(fmus, out, "--pairs", str(pairs),
                                                             "--scheduler", cluster.address,
                                                             "--workers", "2")],
        env=ENV, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    tasks = out / "tasks"
    t0 = time.monotonic()
    # kill once both workers have delivered (under load one may start late and would otherwise
    # be killed before it did anything)
    while len(list(tasks.glob("pair-*.json"))) < 3 or len(_workers_of(tasks)) < 2:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < 300
        time.sleep(0.05)
    done_at_kill = len(list(tasks.glob("pair-*.json")))
    victim = cluster.workers[0]
    os.killpg(victim.pid, signal.SIGKILL)
    victim.wait()
    _, stderr = proc.communicate(timeout=600)
    assert "Traceback" not in stderr, stderr
    assert done_at_kill < pairs, "the campaign ended before the kill: make the runs longer"
    rows = _read_csv(out / "campaign.csv")
    inc = [r for r in rows if r["kind"] == "incremental"]
    assert sorted(int(r["pair"]) for r in inc) == list(range(pairs))        # each once
    assert len({r["key"] for r in inc}) == pairs
    gain = sorted((int(r["pair"]), r["member"]) for r in rows if r["kind"] == "gain")
    assert gain == [(i, m) for i in range(pairs) for m in ("a", "b")]
    results = [json.loads(f.read_text()) for f in tasks.glob("pair-*.json")]
    assert len(results) == pairs
    # both workers delivered results: the victim before its death, the survivor the rest
    assert len({r["worker"] for r in results}) == 2
    assert all(r["complete"] == "true" for r in rows)
    s = json.loads((out / "summary.json").read_text())
    assert s["engine"]["workers"] == 2 and s["engine"]["tasks_computed"] >= pairs
    _assert_exit_code_is_the_verdict(proc.returncode, s, rows)

    # the results are those of an undisturbed evaluation (deterministic co-simulation)
    from generator.campaign.inputs import load_inputs
    from generator.campaign.signals import random_pair as rp
    from generator.campaign.tasks import evaluate_pair, install_fmus
    inp = load_inputs(model=None, fmus_dir=fmus, design="li2", stop_time=4.0, step_size=1e-3)
    install_fmus(inp.files, tmp_path)
    for i in (0, pairs - 1):
        res = evaluate_pair(inp.config, rp(inp.config.signals, 0, i))
        row = next(r for r in inc if int(r["pair"]) == i)
        assert float(row["ratio"]) == res["pair"]["ratio"]


@pytest.mark.slow
def test_local_cluster_search_and_monte_carlo(fmus, tmp_path, capsys):
    """The default engine (a LocalCluster), the worst-case search within its budget and a
    parameter Monte Carlo whose samples equal a direct evaluation."""
    out = tmp_path / "camp"
    code = main(_campaign_args(fmus, out, "--pairs", "3", "--workers", "1", "--search",
                               "--search-budget", "12", "--parameters", "m=±10%",
                               "--samples", "3"))
    s = json.loads((out / "summary.json").read_text())
    _assert_exit_code_is_the_verdict(code, s, _read_csv(out / "campaign.csv"))
    assert s["engine"]["kind"] == "local" and s["engine"]["workers"] == 1
    sr = s["search"]
    assert sr["kind"] == "velocity" and sr["evaluations"] <= 12
    assert "lower bound" in sr["note"]
    ev = _read_csv(out / "search.csv")
    assert len(ev) == sr["evaluations"]
    inside = [float(r["ratio"]) for r in ev if r["rho_in_P"] == "true" and r["ratio"]]
    # the velocity search maximizes its objective (units of the bound); best_ratio is the held ratio
    assert sr["best_objective"] == pytest.approx(max(inside), rel=1e-12)
    assert s["worst_case"]["kind"] == "velocity"
    mc = _read_csv(out / "montecarlo.csv")
    assert len(mc) == 3 and all(0.9 <= float(r["m"]) <= 1.1 for r in mc)
    # integral action: every sample tracks the step without disturbance
    assert all(r["tracks_without_disturbance"] == "true" for r in mc)
    assert s["montecarlo"]["fraction_meets_verdicts"] == \
        sum(r["meets_all"] == "true" for r in mc) / 3

    from generator.campaign.inputs import load_inputs
    from generator.campaign.montecarlo import evaluate_sample, scenarios
    from generator.campaign.tasks import install_fmus
    inp = load_inputs(model=None, fmus_dir=fmus, design="li2", stop_time=4.0, step_size=1e-3)
    install_fmus(inp.files, tmp_path)
    direct = evaluate_sample(inp.config, scenarios(), {"m": float(mc[1]["m"])})
    assert float(mc[1]["d6_max_abs_e_last"]) == direct["scenarios"]["d6"]["max_abs_e_last"]


# ------------------------------------------------------------------------------------------
# bad input: one line, exit code 2, nothing written
# ------------------------------------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("extra, message", [
    (["--pairs", "0"], "--pairs: must be an integer >= 1, got 0"),
    (["--pairs", "2", "--parameters", "mass=±20%"], "--parameters: unknown parameter 'mass'"),
    (["--pairs", "2", "--parameters", "m=20"], "--parameters: 'm=20' is not a range"),
    (["--pairs", "2", "--scheduler", "tcp://127.0.0.1:{port}"],
     "--scheduler tcp://127.0.0.1:{port}: cannot connect to a Dask scheduler"),
    (["--pairs", "2", "--stop-time", "1.0005"], "must be a multiple"),
])
def test_bad_input_exit_2_nothing_written(fmus, tmp_path, capsys, extra, message):
    port = _free_port()                      # nothing listens there
    extra = [e.format(port=port) for e in extra]
    out = tmp_path / "never"
    t0 = time.monotonic()
    code = main(_campaign_args(fmus, out, *extra))
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("lpvfmu: error: ")
    assert message.format(port=port) in lines[0]
    assert "Traceback" not in err
    assert not out.exists()
    assert time.monotonic() - t0 < 30


# ------------------------------------------------------------------------------------------
# the verdict
# ------------------------------------------------------------------------------------------

def _kind(m, m_smooth, count=3):
    return {"max_ratio_rho_in_P": m, "max_ratio_guarantee_applies": m, "count_rho_in_P": count,
            "count_guarantee_applies": count, "max_ratio_u_interpolated_rho_in_P": m_smooth,
            "max_ratio_u_interpolated_guarantee_applies": m_smooth}


def test_verdict_names_the_sampling_and_the_scope():
    from generator.campaign.report import verdict

    ok = verdict("l2", 1.0, {"gain": _kind(1.005, 0.9)}, None, ("gain",), ("any", None))
    assert ok["passed"] is True and "respects gamma" in ok["text"]
    zoh = verdict("l2", 1.0, {"gain": _kind(1.2, 0.9)}, None, ("gain",), ("any", None))
    assert zoh["passed"] is False and zoh["excess_from_sampling"]
    assert "only through the ZOH staircase" in zoh["text"]
    real = verdict("li2", 1.0, {"incremental": _kind(0.9, 0.9), "gain": _kind(0.5, 0.5)},
                   {"kind": "incremental", "best_ratio": 1.3, "best_ratio_u_interpolated": 1.25},
                   ("incremental", "gain"), ("any", None))
    assert real["passed"] is False and not real["excess_from_sampling"]
    assert "search 1.3 (a lower bound) -> 1.300 gamma" in real["text"]
    frozen = verdict("li2", 1.0, {"incremental": _kind(5.0, 5.0), "gain": _kind(4.0, 4.0)}, None,
                     ("incremental", "gain"), ("frozen", None))
    assert frozen["passed"] is None and "informative, not a test" in frozen["text"]
    # a rate-bounded guarantee does not count a search point whose rho moved too fast
    fast = verdict("l2", 1.0, {"gain": _kind(0.9, 0.9)},
                   {"kind": "gain", "best_ratio": 1.5, "best_max_rho_rate": 3.0},
                   ("gain",), ("bounded", 1.0))
    assert fast["passed"] is True


def test_incremental_verdict_against_the_bound_that_applies():
    """li2x (issue 17): the interpolated incremental ratio against gamma, the held one at
    frozen rho against the sampled-data norm; time-varying held ratios only reported."""
    from types import SimpleNamespace

    from generator.campaign.report import velocity_verdict
    cfg = SimpleNamespace(rho_lower=[0.0], rho_upper=[2.0])
    sampled = {"h": 1e-3, "max": 3.0}

    def row(ratio, interp, lo, hi):
        return {"kind": "incremental", "complete": True, "ratio": ratio, "ratio_u_interpolated": interp,
                "guarantee_applies": True, "rho_in_P": True, "max_rho": hi, "min_rho": lo}
    ok = velocity_verdict("li2x", 1.0, [row(1.5, 0.9, 0.0, 0.01), row(2.5, 0.95, 0.0, 1.0)], None,
                          ("any", None), sampled, cfg, kind="incremental")
    assert ok["passed"] is True and "incremental gain" in ok["text"]
    bad = velocity_verdict("li2x", 1.0, [row(3.5, 0.9, 0.0, 0.01)], None, ("any", None), sampled,
                           cfg, kind="incremental")
    assert bad["passed"] is False and "sampled-data norm exceeded" in bad["exceeded"][0]
    bad = velocity_verdict("li2x", 1.0, [row(1.0, 1.2, 0.0, 1.0)], None, ("any", None), sampled,
                           cfg, kind="incremental")
    assert bad["passed"] is False and "interpolated incremental ratio" in bad["exceeded"][0]
