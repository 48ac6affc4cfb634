"""The tables the CLI prints, formatted from the summaries the library returns (the
experiment's of `generate`; the campaign's are in cli_campaign.py)."""

from __future__ import annotations

from .experiment.runner import checks_state, deviations


def _opt(v, spec: str) -> str:
    return "n/a" if v is None else format(v, spec)


def format_experiment_summary(summary: dict) -> str:
    """The table `generate` prints for either kind of summary."""
    if summary.get("kind") == "paper":
        return format_paper_table(summary)
    return format_experiment_table(summary)


def _pct(v) -> str:
    return _opt(v, "8.1f") + "%"


def _settle(m: dict) -> str:
    t = m.get("settling_time")
    return _opt(t, "7.2f") + ("s" if t is not None else "")


def _rho_range(m: dict) -> str:
    if m.get("min_rho") is None:
        return "n/a"
    return f"[{m['min_rho']:.3g}, {m['max_rho']:.3g}]"


def format_paper_table(summary: dict) -> str:
    """One line per run (the `generate` command prints it)."""
    head = (f"{'run':<9} {'checks':<6} {'overshoot':>9} {'undershoot':>10} {'peak|e|':>8} "
            f"{'t_settle':>8} {'max|e|5s':>9} {'p2p e 5s':>9} {'rho range':>17} {'t out P':>7} "
            f"{'u range [N]':>17} {'|dy| (b)':>9} {'|dy| (a)':>9}")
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
            f"{name:<9} {ok:<6} {_pct(m['overshoot_percent']):>9} "
            f"{_pct(m.get('undershoot_percent')):>10} {_opt(m.get('peak_abs_e_after_change'), '8.3g'):>8} "
            f"{_settle(m):>8} "
            f"{m['max_abs_e_last']:9.2e} {m['peak_to_peak_e_last']:9.2e} {_rho_range(m):>17} "
            f"{m['time_rho_outside']:6.2f}s {'[' + format(m['u_min'], '.3g') + ', ' + format(m['u_max'], '.3g') + ']':>17} "
            f"{_opt(db, '9.1e'):>9} {_opt(da, '9.1e'):>9}")
    claim = summary.get("claim") or {}
    if claim:
        lines.append(claim["statement"])
        lines += [f"  {e}" for e in claim.get("evidence", [])]
    lines += _notes(summary)
    lines.append(f"figures: {summary.get('out_dir')}")
    lines.append("comparisons: " + ("passed" if summary.get("passed") else "FAILED"))
    return "\n".join(lines)


_VERDICT = {True: "yes", False: "NO", None: "n/a"}


def format_experiment_table(summary: dict) -> str:
    """One line per run, then the verdicts (the `generate` command prints it)."""
    exp = summary["experiment"]
    w = _run_width(summary)
    head = (f"{'run':<{w}} {'checks':<6} {'tracks':<6} {'rho in P':<8} "
            f"{'overshoot':>9} {'undershoot':>10} {'peak|e|':>8} {'t_settle':>8} {'max|e| q4':>9} "
            f"{'rho range':>17} {'t out P':>7} {'t sat':>7} "
            f"{'u range':>17} {'|dy| (b)':>9} {'|dy| (a)':>9}")
    gammas = ", ".join(f"{d} {g:.4g}" for d, g in summary.get("gamma", {}).items())
    lines = [f"experiment of {summary.get('model')} ({'declared' if exp['declared'] else 'default'}"
             f"): {len(exp['cases'])} case(s), {exp['stop_time']:g} s, h = {exp['step_size']:g} s, "
             f"{summary.get('mode')}; gamma: {gammas}", head, "-" * len(head)]
    for r in summary["runs"]:
        name = f"{r['design']}_{r['case']}"
        if not r.get("complete"):
            lines.append(f"{name:<{w}} FAIL {r.get('error')}")
            continue
        m = r["metrics"]
        db, da = deviations(r)
        ok = checks_state(r)
        v = r.get("verdicts", {})
        u_range = f"[{m['u_min']:.3g}, {m['u_max']:.3g}]"
        sat = m.get("time_saturated")
        lines.append(
            f"{name:<{w}} {ok:<6} {_VERDICT[v.get('tracks')]:<6} "
            f"{_VERDICT[v.get('rho_inside_P')]:<8} "
            f"{_pct(m['overshoot_percent']):>9} {_pct(m.get('undershoot_percent')):>10} "
            f"{_opt(m.get('peak_abs_e_after_change'), '8.3g'):>8} {_settle(m):>8} "
            f"{m['max_abs_e_last']:9.2e} {_rho_range(m):>17} "
            f"{m['time_rho_outside']:6.2f}s {_opt(sat, '6.2f') + ('s' if sat is not None else ''):>7} "
            f"{u_range:>17} {_opt(db, '9.1e'):>9} {_opt(da, '9.1e'):>9}")
    for r in summary["runs"]:       # the verdict in words of every run that does not track
        text = (r.get("transient") or {}).get("text")
        if r.get("complete") and text and text != "tracks":
            lines.append(f"{r['design']}_{r['case']}: {text}")
    if any("time_saturated" in r.get("metrics", {}) for r in summary["runs"] if r.get("complete")):
        lines.append("t sat: time some input is held at its actuator limit (the guarantee's bound "
                     "does not hold then)")
    if summary.get("tracks_rule"):
        lines.append(f"tracks: {summary['tracks_rule']}")
    lines += _notes(summary)
    lines.append(f"figures: {summary.get('out_dir')}")
    lines.append("comparisons: " + ("passed" if summary.get("passed") else "FAILED"))
    return "\n".join(lines)


def _notes(summary: dict) -> list[str]:
    """What each checks state that occurs means, and the notes of the references (a failed
    continuous reference is the reference's failure, reported, not the FMUs')."""
    states = {checks_state(r) for r in summary["runs"] if r.get("complete")}
    lines = []
    if "FAIL" in states:
        failed = [f"{_name(r)}: " + ", ".join(k for k, v in r["checks"].items() if v is False)
                  for r in summary["runs"] if r.get("complete") and checks_state(r) == "FAIL"]
        lines.append("FAIL: a check of the co-simulation failed (" + "; ".join(failed) + ")")
    if "pass" in states:
        lines.append("pass: every check of the run holds (the co-simulation agrees with the "
                     "references within the tolerances; u within its limits, if any)")
    if "info" in states:
        lines.append("info: a comparison of the run is not checked (rho left P, a run the "
                     "paper's loop amplifies, or a reference that failed)")
    for r in summary["runs"]:
        if not r.get("complete"):
            continue
        for key, what in (("sampled_data_reference_note", "sampled-data reference"),
                          ("continuous_reference_note", "continuous reference")):
            if r.get(key):
                lines.append(f"{_name(r)}: info: {what} {r[key]}")
        if r.get("checks_window_note"):
            lines.append(f"{_name(r)}: info: {r['checks_window_note']}")
    return lines


def _name(r: dict) -> str:
    return f"{r['design']}_{r['case']}" if "case" in r else f"{r['design']}_d{r['disturbance_N']:g}"


def _run_width(summary: dict) -> int:
    return max([9] + [len(f"{r['design']}_{r['case']}") for r in summary["runs"]])
