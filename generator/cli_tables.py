"""The tables the CLI prints, formatted from the summaries the library returns (the
experiment's of `generate`; the campaign's are in cli_campaign.py)."""

from __future__ import annotations

from .experiment.runner import checks_state, deviations
from .experiment.scenario import TRACK_TOL


def _opt(v, spec: str) -> str:
    return "n/a" if v is None else format(v, spec)


def format_experiment_summary(summary: dict) -> str:
    """The table `generate` prints for either kind of summary."""
    if summary.get("kind") == "paper":
        return format_paper_table(summary)
    return format_experiment_table(summary)


def format_paper_table(summary: dict) -> str:
    """One line per run (the `generate` command prints it)."""
    head = (f"{'run':<9} {'checks':<6} {'overshoot':>9} {'t_settle':>8} {'max|e|5s':>9} "
            f"{'p2p e 5s':>9} {'max rho':>8} {'t out P':>7} {'u range [N]':>17} "
            f"{'|dy| (b)':>9} {'|dy| (a)':>9}")
    lines = [f"paper's experiment: reference {summary.get('reference_signal')}, "
             f"{summary.get('stop_time'):g} s, h = {summary.get('step_size'):g} s, "
             f"{summary.get('mode')}", head, "-" * len(head)]
    for r in summary["runs"]:
        name = f"{r['design']}_d{r['disturbance_N']:g}"
        if not r.get("complete"):
            lines.append(f"{name:<9} FAIL {r.get('error')}")
            continue
        m = r["metrics"]
        db, da = deviations(r)
        ok = checks_state(r)
        lines.append(
            f"{name:<9} {ok:<6} {_opt(m['overshoot_percent'], '8.1f') + '%':>9} "
            f"{_opt(m['settling_time'], '7.2f') + ('s' if m['settling_time'] is not None else ''):>8} "
            f"{m['max_abs_e_last']:9.2e} {m['peak_to_peak_e_last']:9.2e} {m['max_rho']:8.3g} "
            f"{m['time_rho_outside']:6.2f}s {'[' + format(m['u_min'], '.3g') + ', ' + format(m['u_max'], '.3g') + ']':>17} "
            f"{_opt(db, '9.1e'):>9} {_opt(da, '9.1e'):>9}")
    claim = summary.get("claim") or {}
    if claim:
        lines.append(claim["statement"])
        lines += [f"  {e}" for e in claim.get("evidence", [])]
    lines.append(f"figures: {summary.get('out_dir')}")
    lines.append("comparisons: " + ("passed" if summary.get("passed") else "FAILED"))
    return "\n".join(lines)


_VERDICT = {True: "yes", False: "NO", None: "n/a"}


def format_experiment_table(summary: dict) -> str:
    """One line per run, then the verdicts (the `generate` command prints it)."""
    exp = summary["experiment"]
    head = (f"{'run':<{_run_width(summary)}} {'checks':<6} {'tracks':<6} {'rho in P':<8} "
            f"{'overshoot':>9} {'t_settle':>8} {'max|e| q4':>9} {'max rho':>8} {'t out P':>7} "
            f"{'u range':>17} {'|dy| (b)':>9} {'|dy| (a)':>9}")
    gammas = ", ".join(f"{d} {g:.4g}" for d, g in summary.get("gamma", {}).items())
    lines = [f"experiment of {summary.get('model')} ({'declared' if exp['declared'] else 'default'}"
             f"): {len(exp['cases'])} case(s), {exp['stop_time']:g} s, h = {exp['step_size']:g} s, "
             f"{summary.get('mode')}; gamma: {gammas}", head, "-" * len(head)]
    for r in summary["runs"]:
        name = f"{r['design']}_{r['case']}"
        if not r.get("complete"):
            lines.append(f"{name:<{_run_width(summary)}} FAIL {r.get('error')}")
            continue
        m = r["metrics"]
        db, da = deviations(r)
        ok = checks_state(r)
        v = r.get("verdicts", {})
        u_range = f"[{m['u_min']:.3g}, {m['u_max']:.3g}]"
        lines.append(
            f"{name:<{_run_width(summary)}} {ok:<6} {_VERDICT[v.get('tracks')]:<6} "
            f"{_VERDICT[v.get('rho_inside_P')]:<8} "
            f"{_opt(m['overshoot_percent'], '8.1f') + '%':>9} "
            f"{_opt(m['settling_time'], '7.2f') + ('s' if m['settling_time'] is not None else ''):>8} "
            f"{m['max_abs_e_last']:9.2e} {_opt(m['max_rho'], '8.3g'):>8} "
            f"{m['time_rho_outside']:6.2f}s {u_range:>17} {_opt(db, '9.1e'):>9} {_opt(da, '9.1e'):>9}")
    saturated = [f"{r['design']}_{r['case']} {r['metrics']['time_saturated']:.3g} s" for r in summary["runs"]
                 if r.get("complete") and "time_saturated" in r.get("metrics", {})]
    if saturated:       # a model with actuator limits
        lines.append("time saturated (the guarantee's bound does not hold then): " + ", ".join(saturated))
    lines.append("ok: the co-simulation agrees with the references (info: rho left P, deviations "
                 "only reported); tracks: max|e| over the last quarter <= "
                 f"{TRACK_TOL * 100:g} % of the reference's span")
    lines.append(f"figures: {summary.get('out_dir')}")
    lines.append("comparisons: " + ("passed" if summary.get("passed") else "FAILED"))
    return "\n".join(lines)


def _run_width(summary: dict) -> int:
    return max([9] + [len(f"{r['design']}_{r['case']}") for r in summary["runs"]])
