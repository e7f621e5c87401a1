"""The calibration report: residual plots, a text and an HTML summary, the values as JSON.

:func:`write_calibration_report` writes into a folder

* ``summary.txt`` - :func:`summary_text`: identified values with standard errors, the
  quantities the data could NOT identify and why (what to record), before/after metrics and
  data-quality notes;
* ``calibration.json`` - the same, machine-readable (per-session F/T bias included);
* ``report.html`` - the summary and the figures;
* ``tip_residuals.png`` - tracked tip minus model (x, z [mm], angle [deg]) with the base and the
  calibrated design, against time;
* ``hysteresis.png`` - encoder displacement against tension per cable, pulling and releasing,
  measured and modelled (calibrated design);
* ``compliance.png`` - encoder minus bare model against tension per cable, with the fitted table;
* ``ft_residuals.png`` - F/T residual per static pose and channel;
* ``austenite.png`` - the fitted ``xi(bend)`` law (when fitted).

Units: mm, N, N*mm, rad (degrees on angle axes).
"""

from __future__ import annotations

import html
import json
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from .data import run_gravity
from .evaluate import evaluate_rows
from .friction import _mechanics_rows
from .result import CalibrationResult, format_value, summary_text

__all__ = ["write_calibration_report"]


def _json(res: CalibrationResult) -> dict[str, Any]:
    def num(x: Any) -> Any:
        return None if x is None or not np.isfinite(x) else float(x)

    return {
        "base_design": res.base.name,
        "sessions": [r.source for r in res.runs],
        "quantities": [
            {
                "key": q.key,
                "label": q.label,
                "value": num(q.value),
                "std": num(q.std),
                "base": num(q.base),
                "unit": q.unit,
                "identified": q.identified,
                "source": q.source,
                "reason": q.reason,
            }
            for q in res.quantities
        ],
        "xi_table": None if res.params.xi is None else res.params.xi.tolist(),
        "compliance": [None if t is None else t.tolist() for t in res.params.compliance],
        "bias": {k: v.tolist() for k, v in res.bias.items()},
        "bias_noise": {k: v.tolist() for k, v in (res.ft.bias_noise if res.ft is not None else {}).items()},
        "mass_g": num(res.mass_g),
        "metrics": _finite(res.metrics),
        "warnings": res.warnings,
        "check": {
            k: {"base": num(e.base), "calibrated": num(e.calibrated), "n": e.n, "unit": e.unit}
            for k, e in res.check.items()
        },
        "refused": res.refused,
    }


def _finite(obj: Any) -> Any:
    """``obj`` with every non-finite float replaced by None (strict JSON)."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def _plot_tip(res: CalibrationResult, path: Path) -> Path | None:
    b = res.bending
    if b is None or b.t is None or b.residual_before is None or b.residual_after is None:
        return None
    fig, axs = plt.subplots(3, 1, figsize=(8, 6.5), sharex=True)
    order = np.argsort(b.t)
    t = np.arange(len(order))
    for k, (ax, lab, f) in enumerate(zip(axs, ("x [mm]", "z [mm]", "angle [deg]"), (1.0, 1.0, np.degrees(1.0)))):
        ax.plot(t, b.residual_before[order, k] * f, ".", ms=2, color="tab:gray", label="base design")
        ax.plot(t, b.residual_after[order, k] * f, ".", ms=2, color="tab:blue", label="calibrated")
        ax.axhline(0, color="k", lw=0.5)
        ax.set_ylabel(f"tip {lab}\nmeasured - model")
        ax.grid(alpha=0.3)
    axs[0].legend(fontsize=8)
    axs[0].set_title(f"Tracked tip residuals: mean position error {b.tip_err_before:.3f} -> {b.tip_err_after:.3f} mm")
    axs[-1].set_xlabel("tracker row (sessions in order)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _plot_hysteresis(res: CalibrationResult, path: Path) -> Path | None:
    T = np.vstack([r.tensions for r in res.runs])
    D = np.vstack([r.displacements for r in res.runs])
    E = np.vstack([r.eta for r in res.runs])
    use = np.flatnonzero(_mechanics_rows(T, E, 0.5, 0.15))
    if not len(use):
        return None
    use = use[np.linspace(0, len(use) - 1, min(len(use), 600)).astype(int)]
    T, D, E = T[use], D[use], E[use]
    m = evaluate_rows(res.design, T, E, gravity=run_gravity(res.runs))
    nc = res.base.n_cables
    fig, axs = plt.subplots(1, nc, figsize=(4.5 * nc, 3.8), squeeze=False)
    for a, ax in enumerate(axs[0]):
        load = T[:, a] >= 0.5
        for sgn, col, lab in ((1, "tab:red", "pulling"), (-1, "tab:blue", "releasing")):
            s = load & (E[:, a] == sgn)
            ax.plot(D[s, a], T[s, a], ".", ms=2, color=col, label=f"measured, {lab}")
            o = np.argsort(T[s, a])
            ax.plot(m.displacements[s, a][o], T[s, a][o], "-", lw=1, color=col, alpha=0.7, label=f"model, {lab}")
        ax.set_xlabel("cable displacement [mm]")
        ax.set_ylabel("tension [N]")
        ax.set_title(f"cable {res.base.cables[a].name}")
        ax.grid(alpha=0.3)
    axs[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _plot_compliance(res: CalibrationResult, path: Path) -> Path | None:
    c = res.compliance
    if c is None or not any(s is not None for s in c.samples):
        return None
    nc = res.base.n_cables
    fig, axs = plt.subplots(1, nc, figsize=(4.5 * nc, 3.6), squeeze=False)
    for a, ax in enumerate(axs[0]):
        sample = c.samples[a]
        if sample is not None:
            Ta, r, e = sample
            ax.plot(Ta[e == 1], r[e == 1] * 1e3, ".", ms=2, color="tab:red", label="pulling")
            ax.plot(Ta[e == -1], r[e == -1] * 1e3, ".", ms=2, color="tab:blue", label="releasing")
        table = c.tables[a]
        if table is not None:
            ax.plot(table[:, 0], table[:, 1] * 1e3, "k-o", ms=3, lw=1.2, label="fitted table")
        ax.set_xlabel("tension [N]")
        ax.set_ylabel("encoder - model [um]")
        ax.set_title(f"cable {res.base.cables[a].name}")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
        else:
            ax.text(0.5, 0.5, "no loaded rows", ha="center", transform=ax.transAxes)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _plot_ft(res: CalibrationResult, path: Path) -> Path | None:
    f = res.ft
    if f is None:
        return None
    fig, ax = plt.subplots(figsize=(7, 3.4))
    labels = ["Fx [mN]", "Fy [mN]", "Fz [mN]", "Tx [uN*m]", "Ty [uN*m]", "Tz [uN*m]"]
    for k in range(6):
        ax.plot(np.full(f.n_poses, k) + np.linspace(-0.2, 0.2, f.n_poses), f.pose_residuals[:, k] * 1e3, "o", ms=4)
    ax.set_xticks(range(6), labels)
    ax.axhline(0, color="k", lw=0.5)
    ax.set_ylabel("residual per static pose")
    ax.set_title(f"F/T fit over {f.n_poses} static poses")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _plot_xi(res: CalibrationResult, path: Path) -> Path | None:
    b = res.bending
    if b is None or b.xi is None:
        return None
    fig, ax = plt.subplots(figsize=(5, 3.4))
    sd = b.xi_std if b.xi_std is not None else np.zeros(len(b.xi))
    ax.errorbar(np.degrees(b.xi[:, 0]), b.xi[:, 1], yerr=1.96 * np.nan_to_num(sd), fmt="o-", capsize=3)
    ax.set_xlabel("flexure bend [deg]")
    ax.set_ylabel("austenite fraction xi")
    ax.set_ylim(min(0.0, float(np.min(b.xi[:, 1])) - 0.05), 1.05)
    ax.set_title("fitted xi(bend) (95% bars)")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_calibration_report(res: CalibrationResult, out_dir: str | Path) -> dict[str, Path]:
    """Write the report of a :class:`~.run.CalibrationResult` into ``out_dir`` (created).

    Returns
    -------
    dict of str -> Path
        ``"summary"``, ``"json"``, ``"html"`` and one entry per figure written.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {}
    text = summary_text(res)
    (out / "summary.txt").write_text(text + "\n")
    files["summary"] = out / "summary.txt"
    (out / "calibration.json").write_text(json.dumps(_json(res), indent=2, allow_nan=False))
    files["json"] = out / "calibration.json"
    for name, fn in (
        ("tip_residuals", _plot_tip),
        ("hysteresis", _plot_hysteresis),
        ("compliance", _plot_compliance),
        ("ft_residuals", _plot_ft),
        ("austenite", _plot_xi),
    ):
        p = fn(res, out / f"{name}.png")
        if p is not None:
            files[name] = p
    missing = [q for q in res.quantities if not q.identified]
    rows = "".join(
        f"<tr><td>{html.escape(q.label)}</td><td>{html.escape(format_value(q.value, q.std))}</td>"
        f"<td>{html.escape(q.unit)}</td>"
        f"<td>{html.escape(format_value(q.base))}</td><td>{html.escape(q.source)}</td></tr>"
        for q in res.quantities
        if q.identified and q.key != "bias"
    )
    miss = "".join(f"<li><b>{html.escape(q.label)}</b>: {html.escape(q.reason)}</li>" for q in missing)
    figs = "".join(
        f'<h3>{k.replace("_", " ")}</h3><img src="{p.name}" style="max-width:100%">'
        for k, p in files.items()
        if p.suffix == ".png"
    )
    doc = f"""<!doctype html><html><head><meta charset="utf-8">
<title>Calibration of {html.escape(res.base.name)}</title>
<style>body{{font-family:sans-serif;max-width:1000px;margin:2em auto}}
td,th{{padding:2px 8px;border-bottom:1px solid #ddd}}
.warn{{color:#a00}}</style></head><body>
<h1>Calibration of {html.escape(res.base.name)}</h1>
<p>Sessions: {html.escape(", ".join(r.source for r in res.runs))}</p>
<h2>Identified</h2><table><tr><th>quantity</th><th>value</th><th>unit</th><th>base</th><th>from</th></tr>{rows}</table>
<h2 class="warn">Not identified (base values kept)</h2><ul>{miss or "<li>none</li>"}</ul>
<h2>Summary</h2><pre>{html.escape(text)}</pre>
{figs}
</body></html>"""
    (out / "report.html").write_text(doc)
    files["html"] = out / "report.html"
    return files
