"""``wingguard campaign --importance``: P(breach) by importance sampling over the declared [search] space.

The nominal distribution p is uniform on the declared box (the unit cube
``u`` in ``[0, 1]^d``), and every sample gets its own run seed, so the
estimated quantity is P(breach) = E_p[1{breach(u, seed)}] over both the
parameters and the run's noise.

The proposal is a defensive mixture ``q = alpha * p + (1 - alpha) * prod_j
Beta(a_j, b_j)``: the cross-entropy method fits the Beta factors level by
level (samples whose separation robustness is at or below the level's
``rho``-quantile, floored at 0, are the elite; weighted moments p/q fit
the Beta's mean and variance, smoothed, the standard deviation kept at
0.1 of the range at least, since the robustness is noisy and a few elite
runs can be lucky draws), until the level reaches 0 (the
elite are breaches) or ``ce_levels`` are used. The defensive part bounds
every weight by ``1/alpha``.

The estimate uses fresh samples from the final q only:
``P_hat = mean(1{breach} * w)``, ``w = p/q`` (unbiased for any such q), its
standard error, a normal 95% interval, the effective sample size of the
weights (Kish: (sum w)^2 / sum w^2, over all samples and over the breaches).
With ``ce_levels = 0`` the proposal is p itself: plain Monte Carlo over the
same space, reported with the exact Clopper-Pearson interval.
"""

from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path

import numpy as np
from scipy import stats

from ...config import Scenario
from ...errors import UsageError
from ..stats import clopper_pearson
from .evaluate import Evaluator

__all__ = ["Proposal", "fit_beta", "weighted_estimate", "importance_campaign"]

OUTPUTS = ("importance.json", "samples.csv", "importance.png")  # written into --out: all it accepts there

SEED_STRIDE = 1_000_000  # run seeds of campaign --seed S: S * SEED_STRIDE + sample number


class Proposal:
    """Defensive mixture alpha * Uniform([0,1]^d) + (1 - alpha) * prod Beta(a_j, b_j)."""

    def __init__(self, a, b, alpha: float) -> None:
        self.a, self.b = np.asarray(a, float), np.asarray(b, float)
        self.alpha = float(alpha)

    @classmethod
    def nominal(cls, d: int) -> "Proposal":
        return cls(np.ones(d), np.ones(d), 1.0)

    def pdf(self, U: np.ndarray) -> np.ndarray:
        U = np.atleast_2d(U)
        if self.alpha >= 1.0:
            return np.ones(len(U))
        beta = np.prod(stats.beta.pdf(U, self.a, self.b), axis=1)
        return self.alpha + (1.0 - self.alpha) * beta

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        d = len(self.a)
        U = rng.random((n, d))  # the defensive share is uniform
        pick = rng.random(n) >= self.alpha
        if pick.any():
            U[pick] = rng.beta(self.a, self.b, size=(int(pick.sum()), d))
        return U

    def as_json(self) -> dict:
        return {"alpha": self.alpha, "a": self.a.round(4).tolist(), "b": self.b.round(4).tolist()}


MIN_STD = 0.1  # of each range: the fitted Beta may not collapse onto a few noise-selected elite runs


def fit_beta(U: np.ndarray, w: np.ndarray, prev: Proposal | None = None, smooth: float = 0.7,
             alpha: float = 0.2) -> Proposal:
    """Beta factors from weighted mean and variance of ``U`` (method of moments), smoothed towards ``prev``."""
    U, w = np.atleast_2d(U), np.asarray(w, float)
    w = w / w.sum()
    m = w @ U
    v = w @ (U - m) ** 2
    if prev is not None:
        pm = prev.a / (prev.a + prev.b)
        pv = prev.a * prev.b / ((prev.a + prev.b) ** 2 * (prev.a + prev.b + 1))
        m = smooth * m + (1 - smooth) * pm
        v = smooth * v + (1 - smooth) * pv
    m = np.clip(m, 0.02, 0.98)
    v = np.clip(v, MIN_STD**2, m * (1 - m) * 0.95)
    k = m * (1 - m) / v - 1.0
    return Proposal(m * k, (1 - m) * k, alpha)


def weighted_estimate(hit: np.ndarray, w: np.ndarray, conf: float = 0.95, w_max: float | None = None) -> dict:
    """Importance-sampling estimate of P from hit indicators and weights p/q of samples drawn from q."""
    hit, w = np.asarray(hit, bool), np.asarray(w, float)
    n = len(hit)
    y = np.where(hit, w, 0.0)
    p = float(y.mean())
    se = float(y.std(ddof=1) / math.sqrt(n)) if n > 1 else math.nan
    z = float(stats.norm.ppf(0.5 + conf / 2))
    k = int(hit.sum())
    ess = float(w.sum() ** 2 / (w * w).sum())
    ess_hits = float(y.sum() ** 2 / (y * y).sum()) if k else 0.0
    if np.allclose(w, 1.0):
        lo, hi = clopper_pearson(k, n, conf)
        method = "exact Clopper-Pearson (plain Monte Carlo, all weights 1)"
    elif k == 0:
        # every weight is below w_max, so P <= w_max * P_q(breach) <= w_max * (exact upper bound of 0/n)
        lo, hi = 0.0, float(w_max if w_max is not None else w.max()) * clopper_pearson(0, n, conf)[1]
        method = "no breach: w_max x exact upper bound of 0/n under q"
    else:
        lo, hi = max(0.0, p - z * se), p + z * se
        method = "normal, from the weighted estimator's standard error"
    return {"estimate": p, "std_error": se, "ci95": [lo, hi], "interval": method, "n": n, "breaches": k,
            "ess": ess, "ess_breaches": ess_hits, "max_weight": float(w.max())}


def importance_campaign(scn: Scenario, runs: int, out: Path, *, seed: int = 0, ce_runs: int = 200,
                        ce_levels: int = 5, rho_quantile: float = 0.2, alpha: float = 0.2,
                        workers: int | None = None, scheduler: str | None = None, progress: bool = True,
                        cmd: str = "wingguard campaign --importance") -> dict:
    """Fit a proposal by cross-entropy, then estimate P(breach) from ``runs`` fresh samples."""
    from tqdm import tqdm

    if runs < 2:
        raise UsageError(f"--runs must be at least 2 for --importance, got {runs}")
    out = Path(out)
    from ..runner import check_search_out

    check_search_out(out, OUTPUTS)
    out.mkdir(exist_ok=True)
    t0 = time.perf_counter()
    rng = np.random.default_rng([seed, 11])
    total = ce_runs * ce_levels + runs
    bar = tqdm(total=total, unit="run", desc=f"importance {scn.name}", disable=not progress, dynamic_ncols=True)
    samples: list[dict] = []
    levels = []

    def draw(q: Proposal, n: int, stage: str, ev: Evaluator) -> tuple[np.ndarray, list[dict], np.ndarray]:
        U = q.sample(n, rng)
        base = len(samples)
        jobs = [(base + i, ev.space.point(u), seed * SEED_STRIDE + base + i) for i, u in enumerate(U)]
        rows = ev.evaluate(jobs)
        w = 1.0 / q.pdf(U)  # p = 1 on the unit cube
        for u, r, wi in zip(U, rows, w):
            r.update(stage=stage, u=[float(x) for x in u], weight=float(wi))
        samples.extend(rows)
        return U, rows, w

    with Evaluator(scn, workers, scheduler, progress=bar.update) as ev:
        d = ev.space.dim
        q = Proposal.nominal(d)
        for lev in range(ce_levels):
            U, rows, w = draw(q, ce_runs, f"ce{lev}", ev)
            rho = np.array([r["rho"] if r["ok"] else np.inf for r in rows])
            gamma = max(float(np.quantile(rho, rho_quantile)), 0.0)
            elite = rho <= gamma
            levels.append({"level": lev, "proposal": q.as_json(), "n": len(rows), "gamma": gamma,
                           "elite": int(elite.sum()), "breaches": int((rho < 0).sum())})
            q = fit_beta(U[elite], w[elite], q, alpha=alpha)
            if gamma == 0.0:
                break
        bar.total = len(samples) + runs
        bar.refresh()
        U, rows, w = draw(q, runs, "final", ev)
    bar.close()
    ok = [r for r in rows if r["ok"]]
    if len(ok) < len(rows):
        raise UsageError(f"{scn.name}: {len(rows) - len(ok)} runs of the final stage failed "
                         f"(first: {next(r for r in rows if not r['ok'])['error']}); no estimate")
    hit = np.array([r["breached"] for r in rows])
    est = weighted_estimate(hit, w, w_max=1.0 / q.alpha)
    summary = {
        "scenario": scn.name, "filter": scn.filter.name, "seed": seed, "method":
        "plain Monte Carlo over the declared space" if ce_levels == 0 else
        "importance sampling, cross-entropy proposal (defensive Beta mixture)",
        "space": {k: list(v) for k, v in scn.search.ranges.items()}, "nominal": "uniform on the declared box",
        "ce_levels": levels, "final_proposal": q.as_json(), "runs_total": len(samples),
        "p_breach": est["estimate"], **{k: v for k, v in est.items() if k != "estimate"},
        "min_separation": min(r["min_separation"] for r in ok),
        "elapsed_s": round(time.perf_counter() - t0, 1), "command": cmd,
    }
    keys = ev.space.keys
    with open(out / "samples.csv.tmp", "w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(["sample", "stage", "seed", *keys, "weight", "rho", "min_separation", "breached", "error"])
        for i, r in enumerate(samples):
            wr.writerow([i, r["stage"], r["seed"], *[repr(r["point"][k]) for k in keys], r["weight"], r["rho"],
                         r["min_separation"], r["breached"], r["error"] or ""])
    (out / "samples.csv.tmp").replace(out / "samples.csv")
    _plot(samples, levels, keys, out / "importance.png", scn.name)
    (out / "importance.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _plot(samples, levels, keys, path: Path, name: str) -> None:
    from ...report.plots import plt

    stages = sorted({r["stage"] for r in samples}, key=lambda s: (s == "final", s))
    d = len(keys)
    fig, axes = plt.subplots(1, d + 1, figsize=(3.2 * (d + 1), 3.6), constrained_layout=True)
    axes = np.atleast_1d(axes)
    cmap = plt.get_cmap("viridis")
    for i, st in enumerate(stages):
        rs = [r for r in samples if r["stage"] == st and r["ok"]]
        color = "tab:red" if st == "final" else cmap(i / max(1, len(stages) - 1))
        axes[0].hist([r["rho"] for r in rs], bins=30, histtype="step", color=color, label=st)
        for j, k in enumerate(keys):
            axes[j + 1].hist([r["u"][j] for r in rs], bins=20, range=(0, 1), histtype="step", color=color,
                             density=True)
    axes[0].axvline(0, color="k", ls="--")
    axes[0].set_xlabel("separation robustness (m)")
    axes[0].set_title(f"{name}: robustness by stage", fontsize=9)
    axes[0].legend(fontsize=7)
    for j, k in enumerate(keys):
        axes[j + 1].set_xlabel(f"{k} (0 = low, 1 = high end)", fontsize=8)
        axes[j + 1].set_title("samples by stage", fontsize=9)
    fig.savefig(path, dpi=100)
    plt.close(fig)
