"""Plots and an HTML report of estimates against the truth or the measurements (matplotlib).

* :func:`plot_forces` - the contact force components against time with 95% bands;
* :func:`plot_s_c` - the contact location against time with its 95% band;
* :func:`plot_regime` - a timeline of each cable's friction regime and the contact mode;
* :func:`plot_nis` - the NIS per update with its chi-square 95% bounds;
* :func:`plot_shapes` - backbone shapes with an uncertainty band (sampled from the state's
  covariance through the chain model) over the true shape;
* :func:`write_report` - all of them for a session file's estimates, plus an HTML summary.

Units: forces in grams-force on the plots (the field's unit), lengths in mm, time in s.
"""

from __future__ import annotations

import html
import json
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402
from scipy import stats  # noqa: E402

from . import GRAM_FORCE_N  # noqa: E402
from .models.regime import CableRegime  # noqa: E402

if TYPE_CHECKING:
    from matplotlib.axes import Axes

    from .models.measurement import MeasurementModel
    from .session import Estimates, TruthData

#: Scores per scenario and estimator: {scenario: {estimator: {metric: value}}}, the metrics of
#: :func:`bayes_proprio.metrics.accuracy` (``force_err_g`` [g], ``s_c_err_mm`` [mm], ...).
Scores = Mapping[str, Mapping[str, Mapping[str, float]]]

__all__ = ["plot_forces", "plot_nis", "plot_regime", "plot_s_c", "plot_shapes", "write_report"]

_COLORS = {"ukf": "tab:blue", "ekf": "tab:orange", "smoother": "tab:green", "baseline": "tab:purple"}


def _color(name: str) -> str:
    return _COLORS.get(name.split("_")[0], "tab:gray")


def plot_forces(ax_list: Sequence[Axes], est: Mapping[str, Estimates], truth: TruthData | None = None) -> None:
    """Fx, Fy, Fz [g] of each estimate set in ``est`` ({name: Estimates}) with 95% bands."""
    for k, ax in enumerate(ax_list):
        for name, e in est.items():
            m = e.mean[:, k] / GRAM_FORCE_N
            sd = np.sqrt(np.clip(e.cov[:, k, k], 0, None)) / GRAM_FORCE_N
            ax.plot(e.t, m, color=_color(name), lw=1, label=name)
            ax.fill_between(e.t, m - 1.96 * sd, m + 1.96 * sd, color=_color(name), alpha=0.2, lw=0)
        if truth is not None:
            ax.plot(truth.t, truth.contact_force[:, k] / GRAM_FORCE_N, "k--", lw=1, label="truth")
        ax.set_ylabel(f"F{'xyz'[k]} [g]")
        ax.grid(alpha=0.3)
    ax_list[0].legend(fontsize=7, ncol=4)


def plot_s_c(ax: Axes, est: Mapping[str, Estimates], truth: TruthData | None = None) -> None:
    """s_c [mm] with 95% bands while in contact."""
    for name, e in est.items():
        inc = e.extra.get("in_contact", np.ones(len(e.t), bool)).astype(bool)
        m = np.where(inc, e.mean[:, 3], np.nan)
        sd = np.sqrt(np.clip(e.cov[:, 3, 3], 0, None))
        ax.plot(e.t, m, color=_color(name), lw=1, label=name)
        ax.fill_between(e.t, m - 1.96 * sd, m + 1.96 * sd, where=inc, color=_color(name), alpha=0.2, lw=0)
    if truth is not None:
        ax.plot(truth.t, np.where(truth.in_contact, truth.s_c, np.nan), "k--", lw=1, label="truth")
    ax.set_ylabel("s_c [mm]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)


def plot_regime(ax: Axes, e: Estimates) -> None:
    """Friction regime of every cable (colour bands) and the contact mode."""
    codes = e.extra.get("regime")
    if codes is None:
        return
    cmap = {
        int(CableRegime.PULLING_IN): "tab:red",
        int(CableRegime.PAYING_OUT): "tab:blue",
        int(CableRegime.STUCK): "tab:gray",
        int(CableRegime.SLACK): "white",
    }
    t = e.t
    for a in range(codes.shape[1]):
        c = codes[:, a]
        start = 0
        for i in range(1, len(c) + 1):
            if i == len(c) or c[i] != c[start]:
                ax.barh(
                    a,
                    t[min(i, len(t) - 1)] - t[start],
                    left=t[start],
                    color=cmap.get(int(c[start]), "k"),
                    edgecolor="none",
                    height=0.8,
                )
                start = i
    mode = e.extra.get("contact_mode")
    if mode is not None:
        ax.plot(t, codes.shape[1] - 0.5 + 0.4 * (mode > 0), "k", lw=1)
    ax.set_yticks(range(codes.shape[1]))
    ax.set_yticklabels([f"cable {a}" for a in range(codes.shape[1])])
    handles = [Rectangle((0, 0), 1, 1, color=v, ec="k") for v in cmap.values()]
    ax.legend(handles, ["pulling in", "paying out", "stuck", "slack"], fontsize=7, ncol=4, loc="upper right")
    ax.set_title("friction regime (line on top: contact)", fontsize=9)


def plot_nis(ax: Axes, e: Estimates) -> None:
    """NIS per update with the chi-square 95% bounds of its degrees of freedom, and where the
    NIS monitor flags a mismatch (``nis_mismatch``)."""
    nis, dof = e.extra.get("nis"), e.extra.get("nis_dof")
    if nis is None or dof is None:
        return
    ok = dof > 0
    ax.semilogy(e.t[ok], nis[ok] / dof[ok], ".", ms=1, color="tab:blue", label="NIS / dof")
    for d in np.unique(dof[ok])[:3]:
        lo, hi = stats.chi2.ppf([0.025, 0.975], d) / d
        ax.axhline(lo, color="k", lw=0.5, ls=":")
        ax.axhline(hi, color="k", lw=0.5, ls=":")
    flag = e.extra.get("nis_mismatch")
    title = "NIS with chi-square 95% bounds (dotted)"
    if flag is not None and np.any(flag):  # the monitor's flag: one contact does not explain the data
        ax.fill_between(
            e.t,
            0,
            1,
            where=flag.astype(bool),
            color="tab:red",
            alpha=0.15,
            lw=0,
            transform=ax.get_xaxis_transform(),
            label="monitor: mismatch",
        )
        title += f"; red: the NIS monitor flags a mismatch ({np.mean(flag):.0%} of the estimates)"
    ax.set_ylabel("NIS / dof")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)


def plot_shapes(
    ax: Axes,
    model: MeasurementModel,
    e: Estimates,
    truth: TruthData | None = None,
    times: Sequence[float] = (0.25, 0.5, 0.75, 1.0),
    n_samples: int = 30,
    seed: int = 0,
    tensions: Callable[[float], np.ndarray | None] | None = None,
) -> None:
    """Backbone shapes at fractions ``times`` of the session: mean, a band from ``n_samples``
    states drawn from the covariance (solved through the chain), and the true shape."""
    rng = np.random.default_rng(seed)
    lay = model.layout
    for frac in times:
        i = min(int(frac * (len(e.t) - 1)), len(e.t) - 1)
        T = tensions(e.t[i]) if tensions is not None else None
        if T is None:
            continue
        X = (
            rng.multivariate_normal(e.mean[i], e.cov[i] + 1e-12 * np.eye(lay.dim), n_samples, method="eigh")
            if np.isfinite(e.cov[i]).all()
            else np.empty((0, lay.dim))
        )  # a point estimate: no band
        X = lay.clip(np.vstack([e.mean[i], X]))
        inc = bool(e.extra.get("in_contact", np.ones(len(e.t), bool))[i])
        b = model.solve(X, T, inc)
        pts = np.array([b[k].backbone() for k in range(len(X)) if b.converged[k]])
        if not len(pts):
            continue
        if len(pts) > 1:
            lo, hi = np.percentile(pts[1:, :, 0], [2.5, 97.5], axis=0)
            ax.fill_betweenx(pts[0, :, 2], lo, hi, color="tab:blue", alpha=0.25, lw=0)
        ax.plot(pts[0, :, 0], pts[0, :, 2], color="tab:blue", lw=1.2)
        if truth is not None:
            j = int(np.argmin(np.abs(truth.t - e.t[i])))
            ax.plot(truth.backbone[j, :, 0], truth.backbone[j, :, 2], "k--", lw=1)
        ax.annotate(f"{e.t[i]:.1f} s", (pts[0, -1, 0], pts[0, -1, 2]), fontsize=7)
    ax.set_aspect("equal")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("z [mm]")
    ax.set_title("backbone: estimate (blue, 95% band) and truth (dashed)", fontsize=9)
    ax.grid(alpha=0.3)


def write_report(
    path: str | Path, out_dir: str | Path, names: list[str] | None = None, metrics: Scores | None = None
) -> Path:
    """PNG figures and ``report.html`` for the estimates stored in a session file."""
    from .design import loads_design
    from .mechanics.chain import ChainModel
    from .models.measurement import MeasurementModel
    from .session import read_estimates, read_session

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    s = read_session(path)
    names = names or s.estimates
    est = {n: read_estimates(path, n) for n in names}
    truth = s.truth
    figs = []
    fig, axes = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    plot_forces(axes[:3], est, truth)
    plot_s_c(axes[3], est, truth)
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(out / "force_and_location.png", dpi=110)
    plt.close(fig)
    figs.append("force_and_location.png")
    main_name = next((n for n in names if n.startswith("ukf")), names[0])
    e = est[main_name]
    fig, axes = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    plot_regime(axes[0], e)
    plot_nis(axes[1], e)
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(out / "regime_and_nis.png", dpi=110)
    plt.close(fig)
    figs.append("regime_and_nis.png")
    design = loads_design(s.design_toml, "session")
    mm = MeasurementModel(ChainModel(design), side=float(e.meta.get("side", -1.0)) if e.meta else -1.0)
    ten = s.streams[next(k for k in s.streams if k.value == "tension")]

    def tensions_at(t: float) -> np.ndarray:
        i = int(np.clip(np.searchsorted(ten.t, t), 0, len(ten.t) - 1))
        T: np.ndarray = np.maximum(ten.values[max(i - 8, 0) : i + 8].mean(axis=0), 0.0)
        return T

    fig, ax = plt.subplots(figsize=(6, 6))
    plot_shapes(ax, mm, e, truth, tensions=tensions_at)
    fig.tight_layout()
    fig.savefig(out / "shapes.png", dpi=110)
    plt.close(fig)
    figs.append("shapes.png")
    rows = ""
    for sc, per in (metrics or {}).items():
        for n, m in per.items():
            rows += "<tr><td>{}</td><td>{}</td>{}</tr>".format(
                html.escape(sc),
                html.escape(n),
                "".join(
                    f"<td>{m.get(k, float('nan')):.3f}</td>"
                    for k in ("force_err_g", "s_c_err_mm", "tip_err_mm", "coverage95", "nees")
                ),
            )
    table = (
        "<table border=1 cellpadding=4><tr><th>scenario</th><th>estimator</th><th>force err [g]</th>"
        "<th>s_c err [mm]</th><th>tip err [mm]</th><th>95% coverage</th><th>NEES/dim</th></tr>" + rows + "</table>"
        if rows
        else ""
    )
    doc = f"""<!doctype html><html><head><meta charset="utf-8"><title>bayes_proprio report</title></head>
<body style="font-family: sans-serif; max-width: 980px">
<h1>bayes_proprio report</h1>
<p>Session <code>{html.escape(str(path))}</code>; design <b>{html.escape(s.design_name)}</b>;
{s.duration_s:.2f} s; estimators {", ".join(html.escape(n) for n in names)}.
Forces in grams-force (1 g = 0.00980665 N), lengths in mm.</p>
{table}
{"".join(f'<p><img src="{f}" style="max-width:100%"></p>' for f in figs)}
<pre>{html.escape(json.dumps(metrics or {}, indent=1))}</pre>
</body></html>"""
    (out / "report.html").write_text(doc)
    return out / "report.html"
