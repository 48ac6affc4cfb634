"""Benchmark of the co-simulation master (cosim.py) and of the continuous reference.

Prints, as medians over repeats:
  * the master's wall time per communication step of the 20 s @ 1 ms closed loop (Duffing plant
    FMU + Li2 controller FMU, 6 N, Gauss-Seidel, recording every step), and a bare loop making
    the same fmpy calls (plant fmi2GetReal, controller fmi2SetReal / fmi2GetReal, plant
    fmi2SetReal, two fmi2DoStep) on the same FMUs with the same ctypes arrays and nothing else;
  * the same two loops on trivial FMUs (two generated gain FMUs y = k u in a chain, same calls):
    here the FMUs cost almost nothing, so the ratio is the master's own overhead;
  * the wall time of the sampled-data reference (b) and of the continuous reference (a) of that
    run on the same 1 ms grid, with the compiled kernel (reference_kernel.py; bench_reference.py
    compares it with the Python engine on all 4 runs of the experiment).
Target: master <= 1.25 x the bare loop; each reference well under a second.

    PYTHONPATH=. python bench/bench_cosim.py [--repeats 5] [--stop-time 20]
"""

from __future__ import annotations

import argparse
import ctypes
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")     # tiny matrices: threads only hurt

import numpy as np  # noqa: E402


def bare_loop(plant_path: Path, ctrl_path: Path, *, plant_get, plant_set, ctrl_get, ctrl_set,
              feeds: dict, n_steps: int, h: float, pass_through: list) -> float:
    """The same fmpy calls as the master's Gauss-Seidel loop, hand-written; seconds per step.

    plant_get etc.: variable names; feeds: {("plant"|"ctrl", index in the set array): samples};
    pass_through: [(src_array, src_index, dst_array, dst_index)] as ("p"|"c", ...) tuples."""
    import fmpy
    from fmpy.fmi2 import FMU2Slave

    fmus = {}
    for tag, path in (("plant", plant_path), ("ctrl", ctrl_path)):
        md = fmpy.read_model_description(str(path))
        udir = fmpy.extract(str(path))
        f = FMU2Slave(guid=md.guid, unzipDirectory=udir,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName=tag)
        f.instantiate()
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
        f.exitInitializationMode()
        vr = {v.name: v.valueReference for v in md.modelVariables}
        fmus[tag] = (f, vr, udir)
    mk = lambda names, vr: ((ctypes.c_uint * len(names))(*[vr[n] for n in names]),
                            (ctypes.c_double * len(names))())
    p, pvr, _ = fmus["plant"]
    c, cvr, _ = fmus["ctrl"]
    pg_vr, pg = mk(plant_get, pvr)
    ps_vr, ps = mk(plant_set, pvr)
    cg_vr, cg = mk(ctrl_get, cvr)
    cs_vr, cs = mk(ctrl_set, cvr)
    npg, nps, ncg, ncs = len(plant_get), len(plant_set), len(ctrl_get), len(ctrl_set)
    pc, cc = p.component, c.component
    times = (h * np.arange(n_steps + 1)).tolist()
    steps = np.diff(h * np.arange(n_steps + 1)).tolist()
    (ci_r, r), = [(i, s) for (tag, i), s in feeds.items() if tag == "ctrl"]
    (pi_d, d), = [(i, s) for (tag, i), s in feeds.items() if tag == "plant"]
    (_, pg_i, _, cs_i), (_, cg_i, _, ps_i) = pass_through
    t0 = time.perf_counter()
    for k in range(n_steps):
        p.fmi2GetReal(pc, pg_vr, npg, pg)
        cs[ci_r] = r[k]
        cs[cs_i] = pg[pg_i]
        c.fmi2SetReal(cc, cs_vr, ncs, cs)
        c.fmi2GetReal(cc, cg_vr, ncg, cg)
        ps[ps_i] = cg[cg_i]
        ps[pi_d] = d[k]
        p.fmi2SetReal(pc, ps_vr, nps, ps)
        t, hk = times[k], steps[k]
        p.fmi2DoStep(pc, t, hk, 1)
        c.fmi2DoStep(cc, t, hk, 1)
    elapsed = time.perf_counter() - t0
    for f, _, _udir in fmus.values():
        f.terminate()
        f.freeInstance()
    return elapsed / n_steps


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--stop-time", type=float, default=20.0)
    ap.add_argument("--step-size", type=float, default=1e-3)
    args = ap.parse_args(argv)

    import fmpy

    from generator.experiment.reference import continuous_reference, sampled_data_reference
    from generator.fmu.build import build_controller_fmu, build_gain_fmu, build_plant_fmu
    from generator.model import builtin_model
    from generator.sim.closed_loop import simulate_closed_loop
    from generator.sim.master import cosimulate
    from generator.synthesis.design import design_controller

    print(f"machine: {platform.platform()}, {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPUs, Python {platform.python_version()}, fmpy {fmpy.__version__}")
    try:
        print(f"load average: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    except OSError:
        pass
    plant = builtin_model()
    _, li2, _ = design_controller(plant, "li2", check=False)
    h, T = args.step_size, args.stop_time
    n = int(round(T / h))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        pf = build_plant_fmu(plant, tmp / "plant.fmu")
        cf = build_controller_fmu(li2, plant, tmp / "li2.fmu")
        g1 = build_gain_fmu(tmp / "gain1.fmu")
        g2 = build_gain_fmu(tmp / "gain2.fmu")
        r = np.where(h * np.arange(n + 1) >= 5.0 - 1e-12, 0.3, 0.0).tolist()
        dist = [6.0] * (n + 1)

        master, bare, master_g, bare_g = [], [], [], []
        for _ in range(args.repeats):
            res = simulate_closed_loop(pf, cf, reference="step:0:0.3:5", disturbance=6.0,
                                       stop_time=T, step_size=h, progress=False)
            master.append(res.loop_time / res.steps_done)
            # the master's plan for this loop: get plant (y, x1, x2), set controller (r, y),
            # get controller (u, rho), set plant (u, d_in), doStep plant, doStep controller
            bare.append(bare_loop(pf, cf, plant_get=["y", "x1", "x2"], plant_set=["u", "d_in"],
                                  ctrl_get=["u", "rho"], ctrl_set=["r", "y"],
                                  feeds={("ctrl", 0): r, ("plant", 1): dist}, n_steps=n, h=h,
                                  pass_through=[("p", 0, "c", 1), ("c", 0, "p", 0)]))
            # trivial FMUs: signal -> gain1.u, gain1.y -> gain2.u; same number of calls
            # (set g1, get g1, set g2, get g2, 2 doSteps), records every step
            res_g = cosimulate({"g1": g1, "g2": g2}, [("g1.y", "g2.u")],
                               signals={"g1.u": "step:0:0.3:5"}, stop_time=T, step_size=h,
                               progress=False)
            master_g.append(res_g.loop_time / res_g.steps_done)
            bare_g.append(bare_loop(g2, g1, plant_get=["y"], plant_set=["u"],
                                    ctrl_get=["y"], ctrl_set=["u", "k"],
                                    feeds={("ctrl", 1): [1.0] * (n + 1), ("plant", 0): r},
                                    n_steps=n, h=h,
                                    pass_through=[("p", 0, "c", 0), ("c", 0, "p", 0)]))
        ref_times, sd_times = [], []
        grid = res.time
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            sampled_data_reference(plant, li2, reference="step:0:0.3:5", disturbance=6.0,
                                   stop_time=T, step_size=h)
            sd_times.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            continuous_reference(plant, li2, reference="step:0:0.3:5", disturbance=6.0,
                                 stop_time=T, t_eval=grid)
            ref_times.append(time.perf_counter() - t0)

    med = statistics.median
    us = 1e6
    print(f"closed loop {T:g} s @ {h:g} s ({n} steps), Li2, 6 N, Gauss-Seidel, record every step")
    print(f"  master (cosim.py)            {med(master) * us:7.2f} us/step")
    print(f"  bare loop, same fmpy calls   {med(bare) * us:7.2f} us/step   "
          f"ratio {med(master) / med(bare):.3f} (target <= 1.25)")
    print("trivial FMUs (two gain FMUs in a chain, same calls)")
    print(f"  master (cosim.py)            {med(master_g) * us:7.2f} us/step")
    print(f"  bare loop, same fmpy calls   {med(bare_g) * us:7.2f} us/step   "
          f"ratio {med(master_g) / med(bare_g):.3f} (target <= 1.25)")
    print(f"sampled-data reference (b), compiled kernel, same grid: {med(sd_times):.3f} s")
    print(f"continuous reference (a), LSODA, compiled kernel, same {len(grid)}-point grid: "
          f"{med(ref_times):.3f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
