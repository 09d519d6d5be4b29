"""Plots of one closed-loop run: separation, estimates vs truth, top-down paths."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .plots import plt, shade_mask

__all__ = ["plot_run"]


def _spans(mask) -> list[tuple[int, int]]:
    m = np.concatenate([[0], np.asarray(mask, dtype=int), [0]])
    dm = np.diff(m)
    return list(zip(np.flatnonzero(dm == 1).tolist(), np.flatnonzero(dm == -1).tolist()))


def plot_run(rec, summary: dict, out: Path) -> list[Path]:
    """Render separation.png, estimates.png and paths.png into ``out``."""
    d, scn = rec.data, rec.scenario
    g = scn.guard
    t = d["t"]
    evade, failsafe, recover = d["mode"] == 1, d["mode"] == 2, d["mode"] == 3
    title = (f"{scn.name} seed {rec.seed}, filter {rec.filter_name}, guard {'on' if rec.guard_enabled else 'OFF'}: "
             f"min separation {summary['min_separation']:.2f} m, breaches {summary['breaches']}")
    paths = []

    fig, ax = plt.subplots(figsize=(12, 5), constrained_layout=True)
    ax.axhspan(0, g.r_safe, color="tab:red", alpha=0.12, lw=0, label=f"below r_safe {g.r_safe:g} m")
    ax.axhspan(g.r_safe, g.r_warn, color="tab:orange", alpha=0.12, lw=0, label=f"below r_warn {g.r_warn:g} m")
    shade_mask(ax, t, evade, "tab:blue", "EVADE", alpha=0.18)
    shade_mask(ax, t, failsafe, "0.5", "FAILSAFE", alpha=0.15)
    if recover.any():
        shade_mask(ax, t, recover, "tab:purple", "RECOVER (closing on the radio range)", alpha=0.15)
    ax.plot(t, d["z"], ".", ms=2.5, color="0.55", label="raw ultrasonic z")
    ax.plot(t, d["r_hat"], color="tab:green", lw=1.2, label=f"estimate r̂ ({rec.filter_name})")
    ax.plot(t, d["r_true"], color="k", lw=1.6, label="true separation")
    ax.axhline(scn.desired_separation, color="k", ls=":", lw=0.8,
               label=f"desired separation {scn.desired_separation:g} m")
    top = max(np.nanmax(d["r_true"]), scn.desired_separation) + 3
    ax.set_ylim(max(0.0, min(np.nanmin(d["r_true"]), g.r_safe) - 3), top)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("separation (m)")
    ax.set_title(title, fontsize=10)
    ax.legend(loc="lower left", ncol=4, fontsize=8)
    ax.grid(alpha=0.3)
    p = Path(out) / "separation.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)

    fig, axes = plt.subplots(3, 1, figsize=(12, 8.5), sharex=True, constrained_layout=True)
    names = (("r", "range r (m)"), ("u", "range rate u (m/s)"), ("a", "range accel a (m/s²)"))
    for ax, (k, label) in zip(axes, names):
        shade_mask(ax, t, d["maneuver"] != 0, "tab:red", "leader maneuver" if k == "r" else None, alpha=0.08)
        shade_mask(ax, t, evade, "tab:blue", "EVADE" if k == "r" else None, alpha=0.15)
        est = d[f"{k}_hat"]
        sd = np.sqrt(d[f"var_{k}"])
        ax.fill_between(t, est - 2 * sd, est + 2 * sd, color="tab:green", alpha=0.15, lw=0,
                        label="±2σ" if k == "r" else None)
        if k == "r":
            ax.plot(t, d["z"], ".", ms=2, color="0.6", label="raw z")
        ax.plot(t, est, color="tab:green", lw=1.1, label="estimate" if k == "r" else None)
        ax.plot(t, d[f"{k}_true"], color="k", lw=1.4, ls="--", label="truth" if k == "r" else None)
        truth = d[f"{k}_true"]
        ax.set_ylim(np.nanmin(truth) - (2 if k == "r" else 1), np.nanmax(truth) + (2 if k == "r" else 1))
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="lower left", ncol=6, fontsize=8)
    axes[-1].set_xlabel("time (s)")
    axes[0].set_title(f"estimates vs truth ({rec.filter_name}); rmse r {summary['rmse_r'] or float('nan'):.3f} m, "
                      f"u {summary['rmse_u'] or float('nan'):.3f} m/s, a {summary['rmse_a'] or float('nan'):.3f} m/s²",
                      fontsize=10)
    p = Path(out) / "estimates.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)

    fig, ax = plt.subplots(figsize=(9, 8), constrained_layout=True)
    ax.plot(d["leader_x"], d["leader_y"], color="tab:red", lw=1.5, label="leader")
    ax.plot(d["wingman_x"], d["wingman_y"], color="tab:blue", lw=1.2, label="wingman")
    wx, wy = d["wingman_x"].copy(), d["wingman_y"].copy()
    wx[~evade], wy[~evade] = np.nan, np.nan
    ax.plot(wx, wy, color="tab:orange", lw=3.5, label="wingman evading", zorder=4)
    starts = [a for a, _ in _spans(evade)]
    if starts:  # an evasion that barely moves the wingman is a dot of the line above: mark where each began
        ax.plot(d["wingman_x"][starts], d["wingman_y"][starts], "v", ms=9, color="tab:orange", mec="k", mew=0.8,
                ls="none", label=f"evasion start ({len(starts)})", zorder=5)
        for n, a in enumerate(starts[:20], 1):
            ax.annotate(f"E{n} {t[a]:.1f}s", (d["wingman_x"][a], d["wingman_y"][a]), xytext=(6, -10),
                        textcoords="offset points", fontsize=7, color="tab:orange")
    for i in range(0, len(t), int(round(10 / scn.period))):
        ax.plot([d["wingman_x"][i], d["leader_x"][i]], [d["wingman_y"][i], d["leader_y"][i]], color="0.7", lw=0.6,
                zorder=1)
        ax.annotate(f"{t[i]:.0f}s", (d["leader_x"][i], d["leader_y"][i]), fontsize=7, color="tab:red")
    ax.plot(d["leader_x"][0], d["leader_y"][0], "o", color="tab:red")
    ax.plot(d["wingman_x"][0], d["wingman_y"][0], "o", color="tab:blue")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("top-down paths (grey: line of sight every 10 s)", fontsize=10)
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    p = Path(out) / "paths.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    if rec.chain:
        from .chain_plots import plot_chain

        paths += plot_chain(rec, summary, out)
    return paths
