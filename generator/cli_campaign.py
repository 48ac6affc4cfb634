"""`lpvfmu campaign`: argparse and printing only (the CLI layer, beside cli.py); the work is the
public API's `run_campaign`."""

from __future__ import annotations

import argparse
import logging
import math
import sys

from .campaign.options import DEFAULT_PAIRS, DEFAULT_SAMPLES, DEFAULT_SEARCH_BUDGET
from .designs import DEFAULT_DESIGN, DESIGN_NAMES
from .interop.engine_c import ENGINES
from .model.experiment import DEFAULT_STEP_SIZE, DEFAULT_STOP_TIME


def add_campaign_parser(subparsers) -> argparse.ArgumentParser:
    """Add the `campaign` sub-command to an argparse sub-parsers object."""
    p = subparsers.add_parser(
        "campaign", help="measure the closed loop's L2 and incremental gains through the FMUs",
        description="Co-simulate the plant and controller FMUs for many exogenous signals and "
        "pairs of them (on Dask), compute ||z||/||w|| and ||z_a - z_b||/||w_a - w_b|| with the "
        "model's weights and compare with gamma; optional worst-case search and parameter Monte "
        "Carlo. Writes DIR/campaign.csv, DIR/summary.json and figures (docs/campaign.md).")
    p.add_argument("model", nargs="?", help="model file (TOML); default: the built-in Duffing "
                   "oscillator (the FMUs in --fmus must come from it)")
    p.add_argument("--fmus", default="fmus", help="folder with the generated FMUs and "
                   "controller JSON (default fmus/)")
    p.add_argument("--design", choices=DESIGN_NAMES, default=DEFAULT_DESIGN, help=f"default: {DEFAULT_DESIGN}")
    p.add_argument("--pairs", type=int, default=DEFAULT_PAIRS,
                   help=f"random signal pairs (default {DEFAULT_PAIRS})")
    p.add_argument("--workers", type=int, help="local workers (default: CPU count; threads "
                   "with --engine c, processes with fmpy); with --scheduler: wait for this many "
                   "workers")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="an existing Dask scheduler, tcp://HOST:PORT (default: a LocalCluster)")
    p.add_argument("--search", nargs="?", const="guaranteed", default=None, metavar="KIND",
                   choices=("guaranteed", "gain", "velocity", "incremental"),
                   help="worst-case search (differential evolution on the workers) of the "
                        "design's guaranteed kind, or of KIND (gain, velocity, incremental), "
                        "which must be a kind the design guarantees")
    p.add_argument("--search-budget", type=int, default=DEFAULT_SEARCH_BUDGET, metavar="N",
                   help=f"evaluations of the search (default {DEFAULT_SEARCH_BUDGET})")
    p.add_argument("--parameters", metavar="RANGES",
                   help="parameter Monte Carlo, e.g. 'm=±20%%,k2=4:6' (NAME=±P%%, NAME=±V or "
                        "NAME=LOW:HIGH)")
    p.add_argument("--samples", type=int, default=DEFAULT_SAMPLES,
                   help=f"Monte Carlo samples (default {DEFAULT_SAMPLES})")
    p.add_argument("--seed", type=int, default=0, help="campaign seed (default 0)")
    p.add_argument("--stop-time", type=float, default=DEFAULT_STOP_TIME,
                   help=f"horizon T of a run (default {DEFAULT_STOP_TIME:g} s)")
    p.add_argument("--step-size", type=float, default=DEFAULT_STEP_SIZE,
                   help=f"communication step h (default {DEFAULT_STEP_SIZE:g} s)")
    p.add_argument("--reference-max", type=float, metavar="R",
                   help="bound of |r| (default: half the output range keeping rho in P)")
    p.add_argument("--disturbance-max", type=float, metavar="D",
                   help="bound of |d_in| (default 5 |W3|)")
    p.add_argument("--out", required=True, help="output folder DIR")
    p.add_argument("--engine", choices=ENGINES, default="c",
                   help="co-simulation engine of the runs: c (compiled, default) or fmpy (the "
                        "reference master); the worst case is re-run through both")
    p.add_argument("--run-timeout", type=float, metavar="SECONDS",
                   help="the watchdog: wall-clock seconds a run may take before it is stopped "
                        "and recorded as failed (default: from the run's length and the step "
                        "cost measured before the campaign, at least 10 s)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=campaign_command)
    return p


def campaign_command(args) -> int:
    """Run the campaign of `args`; print the verdict. Exit code 1 when the measured gain
    exceeds gamma where the guarantee applies, else 0."""
    from .campaign.run import run_campaign

    # a lost worker is part of the plan: dask's own warnings would drown the verdict
    logging.getLogger("distributed").setLevel(logging.ERROR)
    res = run_campaign(model=args.model, fmus_dir=args.fmus, design=args.design,
                       pairs=args.pairs, workers=args.workers, scheduler=args.scheduler,
                       search=args.search is not None,
                       search_kind=None if args.search in (None, "guaranteed") else args.search,
                       search_budget=args.search_budget,
                       parameters=args.parameters, samples=args.samples, seed=args.seed,
                       stop_time=args.stop_time, step_size=args.step_size,
                       reference_max=args.reference_max, disturbance_max=args.disturbance_max,
                       out_dir=args.out, progress=not args.no_progress, engine=args.engine,
                       run_timeout=args.run_timeout)
    print(format_summary(res.summary))
    from .report import write_report
    page = write_report(args.out).page
    print(f"wrote {', '.join(str(p) for p in res.files)}, {page}")
    if res.summary["verdict"].get("judged") is False:
        # no verdict without evidence: the failed runs and the first error, on stderr too
        print(f"lpvfmu: campaign {res.summary['verdict']['text']}", file=sys.stderr)
        return 1
    return 1 if res.passed is False else 0


def _f(v, spec=".4g") -> str:
    missing = v is None or (isinstance(v, float) and not math.isfinite(v))
    return "n/a" if missing else format(v, spec)


def format_summary(s: dict) -> str:
    lines = [f"campaign {s['model']} {s['design']} (preset {s['preset']}, lyapunov "
             f"{s['options'].get('lyapunov')}, points {s['options'].get('points')}): gamma = "
             f"{s['gamma']:.4g}, {s['pairs']} pairs, T = {s['horizon']:g} s, "
             f"h = {s['step_size']:g} s",
             f"{'kind':<12} {'count':>6} {'failed':>6} {'rho in P':>8} {'max in P':>9} "
             f"{'/gamma':>7} {'max all':>9} {'> gamma in P':>12}"]
    for kind, k in s["kinds"].items():
        failed = k['count'] - k.get('complete', k['count'])
        lines.append(f"{kind:<12} {k['count']:>6} {failed:>6} {k['count_rho_in_P']:>8} "
                     f"{_f(k['max_ratio_rho_in_P']):>9} "
                     f"{_f(k['max_ratio_rho_in_P_over_gamma'], '.3f'):>7} "
                     f"{_f(k['max_ratio_all']):>9} {k['count_rho_in_P_above_gamma']:>12}")
    sd = s.get("sampled_data_norm")
    if sd and sd.get("sampled_design"):
        lines.append(f"sampled-data design at h = {sd['h']:g} s: gamma {sd['max']:.4g} bounds the held "
                     f"ratios (any rho_n in P); the deployed controller's frozen-rho lifted norm "
                     f"{sd['frozen_lifted_norm']:.4g} at rho = {sd['at_rho']}")
    elif sd:
        lines.append(f"sampled-data norm at h = {sd['h']:g} s (frozen rho, FMU's ZOH; bound of the "
                     f"held ratios at frozen rho): max {sd['max']:.4g} at rho = {sd['at_rho']}")
    for text in (s.get("verdict") or {}).get("not_guaranteed", {}).values():
        lines.append(text)
    sr = s.get("search")
    if sr:
        lines.append(f"search ({sr['kind']}, {sr['evaluations']} evaluations): best "
                     f"{_f(sr['best_ratio'])} = {_f(sr['best_over_gamma'], '.3f')} gamma with rho "
                     f"in P"
                     + (f" (u held; u interpolated {_f(sr.get('best_ratio_u_interpolated'))}, "
                        f"objective {_f(sr.get('best_objective'), '.3f')} of its bound)"
                        if sr["kind"] == "velocity" else "") + f" ({sr['note']})")
    mc = s.get("montecarlo")
    if mc:
        fr = mc["fractions"]
        lines.append(f"monte carlo ({mc['samples']} samples): meets the experiment's verdicts "
                     f"{fr['meets_all']:.0%} (tracks {fr['tracks_without_disturbance']:.0%}, "
                     f"settles with disturbance {fr['settles_with_disturbance']:.0%}, rho in P "
                     f"{fr['rho_inside_P']:.0%})")
    e = s["engine"]
    lines.append(f"engine: {e['kind']} ({e['workers']} workers), {e['tasks_computed']} tasks "
                 f"computed, {e['tasks_cached']} from the cache, {e['tasks_resubmitted']} "
                 f"resubmitted; {s['wall_time']['total']:.1f} s")
    check = e.get("engine_check")
    if check and "identical" in check:
        lines.append(f"co-simulation engine {e.get('cosimulation')}; the worst case re-run "
                     f"through both engines: " + ("identical trajectories" if check["identical"]
                     else f"max |difference| {check['max_abs_difference']:.3g} (relative "
                          f"{check['max_rel_difference']:.3g})"))
    elif check:
        lines.append(f"co-simulation engine {e.get('cosimulation')}; engine check skipped: "
                     f"{check['skipped']}")
    lines.append(s["verdict"]["text"])
    return "\n".join(lines)
