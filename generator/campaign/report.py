"""The campaign's outputs: campaign.csv, summary.json (with the verdict), search.csv,
montecarlo.csv and the figures (ratio distribution against gamma, the worst case's y, u, rho
with P shaded). Every file is written atomically."""

from __future__ import annotations

import csv
import io
import math
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Mapping, Sequence

import numpy as np

from ..files import atomic_output

if TYPE_CHECKING:
    from .engine import Task
    from .inputs import CampaignInputs
    from .signals import PairSpec

KINDS = ("gain", "velocity", "incremental")
#: the verdict's tolerance on gamma: the FMUs run a sampled-data controller (ZOH at h) and the
#: norms interpolate y between samples; both differ from the continuous design by O(h)
GAMMA_RTOL = 0.01

METRIC_COLUMNS = ("ratio", "ratio_u_interpolated", "rho_in_P", "guarantee_applies", "norm_z",
                  "norm_w", "rho_excess", "max_rho", "min_rho", "max_rho_rate", "max_abs_y",
                  "max_abs_u", "max_abs_e", "rho_clipped_steps", "complete", "error", "sim_time")


def write_text(path: Path, text: str) -> Path:
    with atomic_output(path) as tmp:
        Path(tmp).write_text(text)
    return path


def write_csv(path: Path, columns: Sequence[str], rows: Sequence[Mapping]) -> Path:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns), extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for row in rows:
        w.writerow({k: _cell(row.get(k)) for k in columns})
    return write_text(path, buf.getvalue())


def _cell(v):
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ""
    return v


# ------------------------------------------------------------------------------------------
# Rows and summaries
# ------------------------------------------------------------------------------------------

def applies(kind: str, metrics: Mapping, guarantee_kinds, scope) -> bool:
    """Does the controller's guarantee cover this run or pair? rho in P, a guaranteed kind and
    the rate of rho within the guarantee's (frozen-rho guarantees cover no time-varying run),
    and no actuator saturated (the bound is for the unsaturated loop)."""
    if kind not in guarantee_kinds or not metrics.get("rho_in_P"):
        return False
    if metrics.get("time_saturated"):
        return False
    what, nu = scope
    if what == "any":
        return True
    if what == "bounded":
        return float(metrics.get("max_rho_rate", math.inf)) <= nu
    return False


def summarize_kind(rows: Sequence[Mapping], kind: str, gamma: float) -> dict:
    rows = [r for r in rows if r["kind"] == kind]
    ok = [r for r in rows if r.get("complete") and _finite_number(r.get("ratio"))]
    inside = [r for r in ok if r["rho_in_P"]]
    applying = [r for r in ok if r.get("guarantee_applies")]

    def worst(rs):
        if not rs:
            return None
        w = max(rs, key=lambda r: r["ratio"])
        return {k: w.get(k) for k in ("pair", "member", "mode", "eps", "key", "ratio",
                                      "ratio_u_interpolated", "max_rho",
                                      "min_rho", "max_rho_rate", "norm_z", "norm_w")} | \
            {"parameters": w.get("parameters")}

    m_in = max((r["ratio"] for r in inside), default=None)
    smooth = [r["ratio_u_interpolated"] for r in inside
              if _finite_number(r.get("ratio_u_interpolated"))]
    smooth_applying = [r["ratio_u_interpolated"] for r in applying
                       if _finite_number(r.get("ratio_u_interpolated"))]
    return {"count": len(rows), "complete": len(ok), "count_rho_in_P": len(inside),
            "count_guarantee_applies": len(applying),
            "max_ratio_rho_in_P": m_in,
            "max_ratio_all": max((r["ratio"] for r in ok), default=None),
            "max_ratio_guarantee_applies": max((r["ratio"] for r in applying), default=None),
            "max_ratio_rho_in_P_over_gamma": m_in / gamma if m_in is not None else None,
            "max_ratio_u_interpolated_rho_in_P": max(smooth, default=None),
            "max_ratio_u_interpolated_guarantee_applies": max(smooth_applying, default=None),
            "count_rho_in_P_above_gamma": sum(1 for r in inside if r["ratio"] > gamma),
            "worst_rho_in_P": worst(inside), "worst_all": worst(ok)}


def _finite_number(v) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v)


def verdict(design: str, gamma: float, kinds: Mapping[str, dict], search: dict | None,
            guarantee_kinds, scope, finer: dict | None = None, path: dict | None = None) -> dict:
    """Does the measured gain respect gamma where the guarantee applies? One line and flags.

    Judged on `ratio` (W2 weighs the held u the plant receives); `ratio_u_interpolated` (u
    between samples interpolated, no ZOH staircase) is given beside it: when only the first
    exceeds gamma, the excess is the sampled-data implementation, not the design."""
    what, nu = scope
    parts, respects, smooth_respects, smooth_checked = [], True, True, True
    for kind in guarantee_kinds:
        s = kinds.get(kind) or {}
        # a rate-bounded guarantee covers the runs whose rho moved slowly enough only
        bounded = what == "bounded"
        m = s.get("max_ratio_guarantee_applies" if bounded else "max_ratio_rho_in_P")
        found = [m] if m is not None else []
        smooth = [s.get("max_ratio_u_interpolated_guarantee_applies" if bounded
                        else "max_ratio_u_interpolated_rho_in_P")]
        count = s.get("count_guarantee_applies" if bounded else "count_rho_in_P", 0)
        text = (f"{kind}: campaign max {_fmt(m)} over {count} "
                f"{'pairs' if kind == 'incremental' else 'runs'} with rho in P"
                f"{f' and |d rho/dt| <= {nu:g}' if bounded else ''}")
        search_counts = (search and search.get("kind") == kind
                         and search.get("best_ratio") is not None
                         and (not bounded or (search.get("best_max_rho_rate") or 0.0) <= nu))
        if search_counts:
            found.append(search["best_ratio"])
            smooth.append(search.get("best_ratio_u_interpolated"))
            text += f", search {_fmt(search['best_ratio'])} (a lower bound)"
        smooth = [v for v in smooth if v is not None]
        smooth_checked &= bool(smooth) or not found
        if found:
            top = max(found)
            respects &= top <= gamma * (1 + GAMMA_RTOL)
            text += f" -> {top / gamma:.3f} gamma"
        if smooth:
            top_s = max(smooth)
            smooth_respects &= top_s <= gamma * (1 + GAMMA_RTOL)
            text += f" (u interpolated between samples: {top_s / gamma:.3f} gamma)"
        parts.append(text)
    covered = ("for any rate of rho in P" if what == "any" else
               f"for |d rho/dt| <= {nu:g}" if what == "bounded" else "for frozen rho only")
    ok_word = "respects" if respects else "EXCEEDS"
    if what == "frozen":
        head = (f"{design} (gamma = {gamma:.4g}, guarantee {covered}; these runs have "
                f"time-varying rho, so the comparison is informative, not a test): "
                f"the measured gain {ok_word} gamma")
        passed = None
    else:
        head = (f"{design} (gamma = {gamma:.4g}, guarantee {covered}): the measured gain "
                f"{ok_word} gamma where the guarantee applies (tolerance {GAMMA_RTOL:.0%})")
        passed = respects
    sampling = not respects and smooth_respects and smooth_checked
    if sampling:
        head += (" - only through the ZOH staircase of u weighted by W2 (sampling): with u "
                 "interpolated between samples it respects gamma")
    if finer and finer.get("ratio") is not None:
        parts.append(f"the worst case at h = {finer['step_size']:g}: "
                     f"{finer['ratio_over_gamma']:.3f} gamma (at the campaign's step "
                     f"{finer['ratio_at_step_size'] / gamma:.3f})")
    if path and path.get("max_local_gain") is not None:
        where = "stays in" if path["rho_in_P_along_path"] else "LEAVES"
        parts.append(f"along the worst pair's segment rho {where} P (max "
                     f"{path['max_rho_along_path']:.3g}) and the deployed loop's local "
                     f"incremental gain reaches {path['max_local_gain_over_gamma']:.3f} gamma")
    return {"respects_gamma": respects, "respects_gamma_u_interpolated": smooth_respects,
            "excess_from_sampling": sampling, "guarantee_tested": what != "frozen",
            "passed": passed, "text": head + "; " + "; ".join(parts)}


#: a run counts as frozen-rho when rho moves over at most this share of P's width
FROZEN_SHARE = 0.01


def velocity_verdict(design: str, gamma: float, rows: Sequence[Mapping], search: dict | None,
                     scope, sampled: Mapping | None, cfg, kind: str = "velocity",
                     label: str | None = None) -> dict:
    """The verdict of a velocity guarantee (or, kind='incremental' / 'gain', of an incremental
    one: li2x), each ratio against the bound that applies to it: u interpolated (the
    continuous-time loop) against gamma; u held at frozen rho against the sampled-data norm at
    the campaign's step (lifting.py), with time-varying rho beside it."""
    what, nu = scope
    label = label or {"velocity": "velocity gain", "incremental": "incremental gain",
                      "gain": "gain (implied by the incremental gain)"}[kind]
    unit = "pairs" if kind == "incremental" else "runs"
    sd = (sampled or {}).get("max")
    width = float(np.max(np.asarray(cfg.rho_upper) - np.asarray(cfg.rho_lower))) \
        if len(cfg.rho_upper) else 1.0
    vel = [r for r in rows if r["kind"] == kind and r.get("complete")
           and _finite_number(r.get("ratio"))]
    applying = [r for r in vel if r.get("guarantee_applies")]
    frozen = [r for r in vel if r.get("rho_in_P") and _finite_number(r.get("max_rho"))
              and r["max_rho"] - r["min_rho"] <= FROZEN_SHARE * width]
    interp = [(r["ratio_u_interpolated"], r) for r in applying
              if _finite_number(r.get("ratio_u_interpolated"))]
    held = [(r["ratio"], r) for r in applying]
    held_frozen = [(r["ratio"], r) for r in frozen]
    s_in = bool(search and search.get("best_ratio") is not None and search.get("best_rho_in_P")
                and search.get("kind", kind) == kind
                and (what == "any" or (what == "bounded"
                                       and (search.get("best_max_rho_rate") or 0.0) <= nu)))
    if s_in:
        interp.append((search["best_ratio_u_interpolated"], {"source": "search", **search}))
        held.append((search.get("best_ratio_held", search["best_ratio"]), {"source": "search", **search}))
    covered = ("for any rate of rho in P" if what == "any" else
               f"for |d rho/dt| <= {nu:g}" if what == "bounded" else "for frozen rho only")
    top_i = max(interp, key=lambda p: p[0], default=None)
    top_h = max(held, key=lambda p: p[0], default=None)
    top_f = max(held_frozen, key=lambda p: p[0], default=None)
    exceeded = []
    parts = []
    if top_i is not None:
        ok = top_i[0] <= gamma * (1 + GAMMA_RTOL)
        parts.append(f"{kind}: u interpolated (continuous-time loop): max {top_i[0]:.4g} = "
                     f"{top_i[0] / gamma:.3f} gamma over {len(applying)} {unit} in scope"
                     f"{' + search' if s_in else ''} ({'respects' if ok else 'EXCEEDS'} gamma)")
        if not ok:
            exceeded.append(f"gamma exceeded by {top_i[0] / gamma - 1:+.1%} by the interpolated "
                            f"{kind} ratio; {_cause(top_i[1])}")
    if top_h is not None and sd:
        parts.append(f"u held: max {top_h[0]:.4g} = {top_h[0] / sd:.3f} x the sampled-data norm "
                     f"{sd:.4g} at h = {sampled['h']:g} (time-varying rho: reported beside it)")
    if top_f is not None and sd:
        ok = top_f[0] <= sd * (1 + GAMMA_RTOL)
        parts.append(f"u held at frozen rho ({len(held_frozen)} {unit}): max {top_f[0]:.4g} = "
                     f"{top_f[0] / sd:.3f} x the sampled-data norm ({'respects' if ok else 'EXCEEDS'})")
        if not ok:
            exceeded.append(f"the sampled-data norm exceeded by {top_f[0] / sd - 1:+.1%} by a "
                            f"held ratio at frozen rho; {_cause(top_f[1])}")
    elif sd:
        parts.append("no run with frozen rho: the held ratios are not judged")
    respects = not exceeded
    if what == "frozen":
        passed = None
        head = (f"{design} (gamma = {gamma:.4g}, {label} {covered}; these runs have "
                f"time-varying rho, so the comparison is informative, not a test)")
    else:
        passed = respects
        head = (f"{design} (gamma = {gamma:.4g}, {label} {covered}): the measured {kind} "
                f"ratio {'respects' if respects else 'EXCEEDS'} the bound that applies "
                f"(tolerance {GAMMA_RTOL:.0%})")
    text = head + "; " + "; ".join(parts + exceeded)
    return {"respects_gamma": respects, "passed": passed, "guarantee_tested": what != "frozen",
            "exceeded": exceeded,
            "max_velocity_ratio_u_interpolated": top_i[0] if top_i else None,
            "max_velocity_ratio_held": top_h[0] if top_h else None,
            "max_velocity_ratio_held_frozen_rho": top_f[0] if top_f else None,
            "sampled_data_norm": sd, "text": text}


def sampled_design_verdict(design: str, gamma: float, rows: Sequence[Mapping], search: dict | None,
                           sampled: Mapping, kind: str = "velocity") -> dict:
    """The verdict of a `--sampled` design (synthesis/sampled.py): gamma bounds the HELD ratio of
    its kind (the loop the FMU runs: u held, exact energy) for any rho_n in P, so every held
    ratio in scope (campaign + search) is judged against gamma; the interpolated ratio (the
    continuous-time loop with u interpolated, which this controller is not designed for) is
    reported beside it."""
    unit = "pairs" if kind == "incremental" else "runs"
    vel = [r for r in rows if r["kind"] == kind and r.get("complete")
           and _finite_number(r.get("ratio"))]
    applying = [r for r in vel if r.get("guarantee_applies")]
    held = [(r["ratio"], r) for r in applying]
    interp = [r["ratio_u_interpolated"] for r in applying
              if _finite_number(r.get("ratio_u_interpolated"))]
    s_in = bool(search and search.get("best_ratio") is not None and search.get("best_rho_in_P")
                and search.get("kind", kind) == kind)
    if s_in:
        held.append((search.get("best_ratio_held", search["best_ratio"]), {"source": "search", **search}))
        if _finite_number(search.get("best_ratio_u_interpolated")):
            interp.append(search["best_ratio_u_interpolated"])
    top = max(held, key=lambda p: p[0], default=None)
    exceeded, parts = [], []
    h = sampled["h"]
    if top is not None:
        ok = top[0] <= gamma * (1 + GAMMA_RTOL)
        parts.append(f"{kind}, u held (the sampled-data loop at h = {h:g} s, the guarantee): max "
                     f"{top[0]:.4g} = {top[0] / gamma:.3f} gamma over {len(applying)} {unit} in "
                     f"scope{' + search' if s_in else ''} ({'respects' if ok else 'EXCEEDS'} gamma)")
        if not ok:
            exceeded.append(f"gamma exceeded by {top[0] / gamma - 1:+.1%} by a held {kind} ratio; "
                            f"{_cause(top[1])}")
    else:
        parts.append(f"no {kind} run with rho in P: nothing judged")
    if interp:
        parts.append(f"u interpolated (not the loop this controller is designed for): max "
                     f"{max(interp):.4g} = {max(interp) / gamma:.3f} gamma")
    if sampled.get("frozen_lifted_norm"):
        parts.append(f"frozen-rho lifted norm of the deployed controller {sampled['frozen_lifted_norm']:.4g}")
    respects = not exceeded and top is not None
    head = (f"{design} (gamma = {gamma:.4g}, sampled-data design at h = {h:g} s, {kind} bound for "
            f"any sequence rho_n in P): the measured held {kind} ratio "
            f"{'respects' if respects else 'EXCEEDS' if exceeded else 'was not measured against'} "
            f"gamma (tolerance {GAMMA_RTOL:.0%})")
    return {"respects_gamma": respects, "passed": respects, "guarantee_tested": top is not None,
            "exceeded": exceeded,
            "max_velocity_ratio_u_interpolated": max(interp) if interp else None,
            "max_velocity_ratio_held": top[0] if top else None,
            "max_velocity_ratio_held_frozen_rho": None,
            "sampled_data_norm": gamma, "sampled_design": True,
            "text": head + "; " + "; ".join(parts + exceeded)}


def _cause(row: Mapping) -> str:
    """The measured cause of an excess: sampling share, rate of rho, rho leaving P."""
    held, interp = row.get("ratio") or row.get("best_ratio_held"), \
        row.get("ratio_u_interpolated") or row.get("best_ratio_u_interpolated")
    bits = []
    if _finite_number(held) and _finite_number(interp) and interp > 0:
        bits.append(f"sampling share (held / interpolated) {held / interp:.3f}")
    rate = row.get("max_rho_rate", row.get("best_max_rho_rate"))
    if _finite_number(rate):
        bits.append(f"max |d rho/dt| = {rate:.3g}")
    if _finite_number(row.get("rho_excess")):
        bits.append(f"rho excess over P {row['rho_excess']:.3g}")
    return "measured: " + ", ".join(bits) if bits else "no cause measured"


def _fmt(v) -> str:
    return "n/a" if v is None else f"{v:.4g}"


# ------------------------------------------------------------------------------------------
# Figures
# ------------------------------------------------------------------------------------------

COLORS = {"inside": "#0072BD", "outside": "#D95319", "gamma": "k", "search": "#77AC30",
          "a": "#0072BD", "b": "#D95319"}


def warm_up_figures() -> threading.Thread:
    """Import matplotlib and draw a throw-away figure with the fonts and the mathtext the
    campaign's figures use, in a thread, while the runs go on (their loops run without the
    GIL): the first figure otherwise pays for it after the last run. Join before plotting."""
    def draw():
        try:
            from matplotlib.figure import Figure

            fig = Figure(figsize=(2.0, 1.5))
            ax = fig.subplots()
            ax.plot([0.0, 1.0], [0.0, 1.0], label=r"$\rho$ in P, $\gamma$, $H_\infty$")
            ax.set_xlabel(r"$\|z\|_2 / \|w\|_2$")
            ax.legend(fontsize=7)
            fig.tight_layout()
            _save(fig, None)
        except Exception:       # only a head start: the figures report their own errors
            pass

    thread = threading.Thread(target=draw, name="lpvfmu-figures-warm-up", daemon=True)
    thread.start()
    return thread


def _save(fig, path: Path | None) -> Path | None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    if path is None:            # the warm-up: drawn, not kept
        fig.savefig(io.BytesIO(), format="png", dpi=120)
        return None
    with atomic_output(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=120)
    return path


def plot_ratio_distribution(rows: Sequence[Mapping], gamma: float, path: Path, *,
                            title: str, search: dict | None = None,
                            frozen_max: float | None = None) -> Path:
    """Histograms of the ratios per kind, rho in P vs outside, with gamma, the search's best and
    the largest frozen-rho H-infinity norm of the closed loop."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8.0, 5.6))
    axes = fig.subplots(2, 1)
    for ax, kind in zip(axes, KINDS):
        vals = [(r["ratio"], r["rho_in_P"]) for r in rows
                if r["kind"] == kind and r.get("complete") and _finite_number(r.get("ratio"))
                and r["ratio"] > 0]
        inside = np.array([v for v, i in vals if i])
        outside = np.array([v for v, i in vals if not i])
        allv = np.array([v for v, _ in vals] + [gamma] + ([frozen_max] if frozen_max else []))
        lo, hi = float(allv.min()), float(allv.max())
        log = hi / lo > 20
        edges = (np.geomspace if log else np.linspace)(lo * 0.95, hi * 1.05, 50)
        if inside.size:
            ax.hist(inside, bins=edges, color=COLORS["inside"], alpha=0.8,
                    label=rf"$\rho$ in P ({inside.size})")
        if outside.size:
            ax.hist(outside, bins=edges, histtype="step", color=COLORS["outside"], lw=1.5,
                    label=rf"$\rho$ leaves P ({outside.size})")
        ax.axvline(gamma, color=COLORS["gamma"], lw=1.5, label=rf"$\gamma$ = {gamma:.4g}")
        if frozen_max:
            ax.axvline(frozen_max, color="0.5", lw=1.2, ls=":",
                       label=rf"max frozen-$\rho$ $H_\infty$ = {frozen_max:.4g}")
        if search and search.get("kind") == kind and search.get("best_ratio"):
            ax.axvline(search["best_ratio"], color=COLORS["search"], lw=1.5, ls="--",
                       label=f"search best {search['best_ratio']:.4g} (lower bound)")
        if log:
            ax.set_xscale("log")
        label = (r"$\|z_a - z_b\|_2 / \|w_a - w_b\|_2$ (pairs)" if kind == "incremental"
                 else r"$\|z\|_2 / \|w\|_2$ (runs)")
        ax.set_xlabel(label)
        ax.set_ylabel("count")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    axes[0].set_title(title, fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def _with_unit(text: str, names, units: Mapping[str, str]) -> str:
    """'text [unit]' when every one of `names` has that unit (else the units per name)."""
    found = [units.get(n) or "" for n in names]
    if found and len(set(found)) == 1 and found[0]:
        return f"{text} [{found[0]}]"
    if any(found):
        return f"{text} [" + ", ".join(f"{n}: {u or '-'}" for n, u in zip(names, found)) + "]"
    return text


def plot_worst_case(traj: Mapping, lower, upper, path: Path, *, title: str,
                    output_names, control_names, scheduling_names,
                    units: Mapping[str, str] | None = None,
                    scheduling_maps: Sequence[str] | None = None) -> Path:
    """y (with r), u and rho (P shaded) of the worst case's runs a (and b); units: the model's
    unit per output and control input name, scheduling_maps: rho_k = map(y) as text (rho's
    unit is its map's)."""
    from matplotlib.figure import Figure

    units = dict(units or {})

    t = traj["time"]
    members = [m for m in ("a", "b") if m in traj]
    fig = Figure(figsize=(8.0, 7.2 if len(members) == 1 else 9.0))
    axes = fig.subplots(3 if len(members) == 1 else 4, 1, sharex=True)
    for m in members:
        run = traj[m]
        for i, name in enumerate(output_names):
            axes[0].plot(t, run["y"][:, i], color=COLORS[m], lw=1.2, label=f"{name}, run {m}")
            axes[0].plot(t, run["r"][:, i], color=COLORS[m], lw=0.9, ls="--",
                         label=f"reference, run {m}")
        for j, name in enumerate(control_names):
            axes[1].plot(t, run["u"][:, j], color=COLORS[m], lw=1.0, label=f"{name}, run {m}")
        for k, name in enumerate(scheduling_names):
            axes[2].plot(t, run["rho"][:, k], color=COLORS[m], lw=1.2,
                         label=rf"{name} (raw), run {m}")
    for k in range(len(scheduling_names)):
        axes[2].axhspan(lower[k], upper[k], color="0.85", zorder=0,
                        label="P" if k == 0 else None)
    if len(members) == 2:
        # a near pair's runs overlap: what the incremental ratio measures is their difference
        a, b = traj["a"], traj["b"]
        for i, name in enumerate(output_names):
            axes[3].plot(t, a["y"][:, i] - b["y"][:, i], color="k", lw=1.2,
                         label=f"{name}_a - {name}_b")
            axes[3].plot(t, a["r"][:, i] - b["r"][:, i], color="k", lw=0.9, ls="--",
                         label="r_a - r_b")
        axes[3].set_ylabel(_with_unit("difference a - b", output_names, units))
        axes[2].set_xlabel("")
    axes[0].set_ylabel(_with_unit("output", output_names, units))
    axes[1].set_ylabel(_with_unit("control input", control_names, units))
    axes[2].set_ylabel("scheduling " + (", ".join(f"{n} = {m}" for n, m in
                                                  zip(scheduling_names, scheduling_maps))
                                        if scheduling_maps else "rho"))
    axes[-1].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="upper right", ncol=2)
    axes[0].set_title(title, fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def trajectory_table(traj: Mapping, output_names, control_names, scheduling_names,
                     reference_names, disturbance_names) -> tuple[list[str], np.ndarray]:
    cols, data = ["time"], [traj["time"]]
    for m in ("a", "b"):
        if m not in traj:
            continue
        run = traj[m]
        for key, names in (("r", reference_names), ("d", disturbance_names), ("y", output_names),
                           ("u", control_names), ("rho", scheduling_names)):
            for i, n in enumerate(names):
                cols.append(f"{n}_{m}")
                data.append(run[key][:, i])
    return cols, np.column_stack(data)


def write_table(path: Path, columns: Sequence[str], data: np.ndarray) -> Path:
    buf = io.StringIO()
    buf.write(",".join(columns) + "\n")
    np.savetxt(buf, data, delimiter=",", fmt="%.12g")
    return write_text(path, buf.getvalue())


# ------------------------------------------------------------------------------------------
# summary.json
# ------------------------------------------------------------------------------------------

#: how the ratios are measured (campaign/norms.py)
NORMS_TEXT = ("z = [W1 e; W2 u] (model's weights, at rest at t = 0), w = [r; d_i], d_i = d_in / W3; "
              "exact L2 norms of the held samples over [0, T], y interpolated linearly between "
              "samples (campaign/norms.py)")
FROZEN_TEXT = ("sigma_max of the frozen closed loops w -> z on the controller JSON's verification "
               "points (1e-4..1e4 rad/s)")


@dataclass(frozen=True, eq=False)
class CampaignSummary:
    """What a campaign measured and decided; `to_json()` is summary.json (without "files").
    The inputs' fields (model, design, gamma, guarantee, signal class, frozen-rho peak) are
    read from `inputs`; the prose from the thresholds it states (GAMMA_RTOL)."""

    inputs: CampaignInputs
    seed: int
    pairs: int
    kinds: Mapping[str, dict]
    worst_case: dict | None
    search: dict | None
    montecarlo: dict | None
    verdict: dict
    engine: Mapping
    wall_time: Mapping
    velocity_shifts: Sequence[int] = ()

    @property
    def gain_tolerance(self) -> str:
        return f"verdict: ratio <= gamma (1 + {GAMMA_RTOL:g})"

    def to_json(self) -> dict:
        i, cfg = self.inputs, self.inputs.config
        scope, bound = i.rate_scope
        return {
            "model": i.plant.name, "model_source": i.plant.source_name, "design": i.design.name,
            "preset": i.preset, "options": dict(i.options), "gamma": i.gamma,
            "guarantee": i.guarantee,
            "guarantee_record": i.record.to_json() if i.record else None,
            "sampled_data_norm": i.sampled, "velocity_shifts": list(self.velocity_shifts),
            "guarantee_kinds": list(i.guarantee_kinds),
            "guarantee_rate_scope": scope, "rate_bound": bound,
            "fmus": {"plant": str(i.plant_fmu), "controller": str(i.controller_fmu),
                     "controller_json": str(i.controller_json)},
            "seed": self.seed, "pairs": self.pairs, "runs": 2 * self.pairs,
            "horizon": cfg.signals.stop_time, "step_size": cfg.signals.step_size,
            "signal_class": cfg.signals.describe(), "norms": NORMS_TEXT,
            "gain_tolerance": self.gain_tolerance,
            "frozen_rho": {"max_hinf": i.frozen["max_peak"], "at_rho": i.frozen["max_peak_rho"],
                           "at_rad_s": i.frozen["max_peak_rad_s"], "note": FROZEN_TEXT},
            "kinds": dict(self.kinds), "worst_case": self.worst_case, "search": self.search,
            "montecarlo": self.montecarlo, "verdict": self.verdict, "engine": dict(self.engine),
            "wall_time": dict(self.wall_time)}


# ------------------------------------------------------------------------------------------
# campaign.csv: the rows
# ------------------------------------------------------------------------------------------

def campaign_columns(inputs: CampaignInputs) -> list[str]:
    names = list(inputs.config.signals.parameter_names)
    saturation = ["time_saturated"] if inputs.config.unsaturated else []    # actuator limits
    return (["kind", "pair", "member", "mode", "eps", *METRIC_COLUMNS, *saturation, "seed", "noise_seed",
             "pert_noise_seed"] + names + [f"pert_{n}" for n in names] + ["key"])


def campaign_rows(inputs: CampaignInputs, specs: Sequence[PairSpec], tasks: Sequence[Task],
                  results: Mapping[str, dict], seed: int) -> list[dict]:
    """Per pair: a 'gain' row per run (a, b) and one 'incremental' row. The signal parameters
    are those of w_a (`<name>`) and of the second signal w_p (`pert_<name>`): run b is
    w_a + eps w_p ('near') or w_p ('independent'). In 'incremental' rows norm_z and norm_w are
    ||z_a - z_b|| and ||w_a - w_b||, the rho columns cover both runs."""
    names = inputs.config.signals.parameter_names
    gk, scope = inputs.guarantee_kinds, inputs.rate_scope
    rows = []
    for spec, task in zip(specs, tasks):
        res = results[task.key]
        common = {"pair": spec.index, "mode": spec.mode, "eps": spec.eps, "key": task.key,
                  "seed": seed, "noise_seed": spec.base_seed, "pert_noise_seed": spec.pert_seed}
        base = dict(zip(names, spec.base))
        pert = {f"pert_{n}": v for n, v in zip(names, spec.pert)}
        described = _described(inputs, spec)
        for member in ("a", "b"):
            m = res[member]
            row = {"kind": "gain", "member": member, **common, **m, **base,
                   **(pert if member == "b" else {}),
                   "parameters": described if member == "b" else
                   {k: described[k] for k in ("base", "base_noise_seed")}}
            row["guarantee_applies"] = applies("gain", m, gk, scope)
            rows.append(row)
        a, b, p = res["a"], res["b"], res["pair"]
        row = {"kind": "incremental", "member": "", **common, **base, **pert,
               "ratio": p["ratio"], "ratio_u_interpolated": p["ratio_u_interpolated"],
               "norm_z": p["norm_dz"], "norm_w": p["norm_dw"],
               "rho_in_P": p["rho_in_P"], "rho_excess": p["rho_excess"],
               "complete": p["complete"], "error": a.get("error") or b.get("error"),
               "parameters": described}
        for k, f in (("max_rho", max), ("min_rho", min), ("max_rho_rate", max),
                     ("max_abs_y", max), ("max_abs_u", max), ("max_abs_e", max)):
            vals = [v for v in (a.get(k), b.get(k)) if v is not None and math.isfinite(v)]
            row[k] = f(vals) if vals else None
        row["sim_time"] = a["sim_time"] + b["sim_time"]
        row["rho_clipped_steps"] = max((v for v in (a.get("rho_clipped_steps"),
                                                    b.get("rho_clipped_steps")) if v is not None),
                                       default=None)
        if "time_saturated" in a:       # a model with actuator limits: both runs' time
            row["time_saturated"] = (a["time_saturated"] or 0.0) + (b.get("time_saturated") or 0.0)
        row["guarantee_applies"] = applies("incremental", row, gk, scope)
        rows.append(row)
    return rows


def velocity_rows(inputs: CampaignInputs, specs: Sequence[PairSpec], tasks: Sequence[Task],
                  results: Mapping[str, dict], seed: int) -> list[dict]:
    """Per pair: one 'velocity' row per shift k (member 'k<k>') of the smooth version of w_a:
    ratio (u held) and ratio_u_interpolated of ||z - z(. - k h)|| / ||w - w(. - k h)||; norm_z
    and norm_w those differences' norms; the rho columns those of the smooth run."""
    names = inputs.config.signals.parameter_names
    gk, scope = inputs.guarantee_kinds, inputs.rate_scope
    rows = []
    for spec, task in zip(specs, tasks):
        res = results[task.key]
        m = res["a"]
        for k, v in res["velocity"].items():
            row = {"kind": "velocity", "member": f"k{k}", "pair": spec.index, "mode": "smooth",
                   "eps": None, "key": task.key, "seed": seed, "noise_seed": spec.base_seed,
                   **dict(zip(names, spec.base)),
                   **{c: m.get(c) for c in ("rho_in_P", "rho_excess", "max_rho", "min_rho",
                                            "max_rho_rate", "max_abs_y", "max_abs_u",
                                            "max_abs_e", "rho_clipped_steps", "error",
                                            "sim_time")},
                   "complete": bool(m["complete"] and v["complete"]), "ratio": v["ratio"],
                   "ratio_u_interpolated": v["ratio_u_interpolated"], "norm_z": v["norm_dz"],
                   "norm_w": v["norm_dw"],
                   "parameters": {"class": "smooth", "shift_steps": int(k),
                                  "base": dict(zip(names, spec.base)),
                                  "base_noise_seed": spec.base_seed}}
            row["guarantee_applies"] = applies("velocity", m, gk, scope)
            rows.append(row)
    return rows


def _described(inputs: CampaignInputs, spec: PairSpec) -> dict:
    names = inputs.config.signals.parameter_names
    return {"mode": spec.mode, "eps": spec.eps, "base": dict(zip(names, spec.base)),
            "base_noise_seed": spec.base_seed, "pert": dict(zip(names, spec.pert)),
            "pert_noise_seed": spec.pert_seed}
