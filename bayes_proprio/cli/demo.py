"""``bayes-proprio demo``: the main job (simulate a shipped scenario, filter, smooth, score, report),
or with ``--shape-only`` the chain's shapes under a cable sweep."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .. import GRAM_FORCE_N
from .._typing import FloatArray
from .common import EXIT_FAILED, EXIT_OK


# ------------------------------------------------------------------------------ demo
def _cmd_demo(args: argparse.Namespace) -> int:
    """The main job: simulate a shipped scenario, run the online filters (and the smoother when it
    is available), score them against the truth and write a report."""
    if args.shape_only:
        return _shape_demo(args)
    import time

    from ..filters.online import FilterOptions
    from ..pipeline import filter_session
    from ..report import write_report
    from ..twin import load_scenario, simulate

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    sc = load_scenario(args.scenario)
    res = simulate(sc, duration_s=args.duration)
    session = res.write(out / "session.h5", overwrite=True)
    side = float(res.truth.contact_sides[0]) if len(res.truth.contact_sides) else -1.0
    print(
        f"[{time.perf_counter() - t0:5.1f} s] simulated {sc.name} ({res.duration_s:g} s, twin design perturbed "
        f"{dict(sc.truth_factors)}) -> {session}"
    )
    names = []
    for kind in ("ukf", "ekf"):
        n, est = filter_session(session, FilterOptions(kind=kind, side=side), console=False)
        names.append(kind)
        print(
            f"[{time.perf_counter() - t0:5.1f} s] {kind}: {n} estimates, {est.counters.updates} updates, "
            f"{est.counters.onsets} contact onsets"
        )
    from ..smoothing import smooth_session

    smooth_session(session, side=side)  # the contact surface the filters were given
    names.append("smoother")
    print(f"[{time.perf_counter() - t0:5.1f} s] smoother done")
    metrics = {sc.name: _scores(session, names)}
    report = write_report(session, out, names, metrics)
    print(f"{'estimator':10s} {'force err [g]':>14s} {'s_c err [mm]':>13s} {'tip err [mm]':>13s} {'95% cover':>10s}")
    for name, m in metrics[sc.name].items():
        print(
            f"{name:10s} {m.get('force_err_g', np.nan):14.3f} {m.get('s_c_err_mm', np.nan):13.3f} "
            f"{m.get('tip_err_mm', np.nan):13.3f} {m.get('coverage95', np.nan):10.3f}"
        )
    print(f"[{time.perf_counter() - t0:5.1f} s] report: {report}")
    return EXIT_OK


def _shape_demo(args: argparse.Namespace) -> int:
    from ..design import resolve_design
    from ..mechanics.chain import ChainModel, Contact

    design = resolve_design(args.robot)
    model = ChainModel(design)
    pulls = np.linspace(0.0, args.stroke, args.steps)
    weight = Contact(np.array([-args.weight_g * GRAM_FORCE_N, 0.0, 0.0]), args.s_c, side=1.0)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(
        f"Shape solve on {design.name} ({model.n_elements} BCM elements): cable '{design.cables[0].name}' pulled "
        f"0-{args.stroke} mm, the antagonist paid out 90% as much; free and with {args.weight_g:g} g hanging at "
        f"s_c = {args.s_c} mm."
    )
    print(
        f"{'case':>6s} {'pull':>6s} {'T0 [N]':>8s} {'T1 [N]':>8s} {'bend [deg]':>10s} {'tip x':>8s} {'tip z':>8s}"
        f" {'Fx [N]':>8s} {'Fz [N]':>8s} {'My [N*mm]':>10s} {'status':>10s} {'it':>3s}"
    )
    shapes: dict[str, list[FloatArray]] = {"free": [], "loaded": []}
    failed = 0
    for case, contact in (("free", None), ("loaded", weight)):
        warm = None
        for p in pulls:
            sol = model.solve_displacement([p, -0.9 * p], contact, warm=warm)
            warm = sol.q
            tip = sol.tip_position()
            bend = np.degrees(sol.q[:, 1].sum())
            failed += not sol.converged
            print(
                f"{case:>6s} {p:6.2f} {sol.tensions[0]:8.3f} {sol.tensions[1]:8.3f} {bend:10.2f} {tip[0]:8.3f} "
                f"{tip[2]:8.3f} {sol.wrench[0]:8.4f} {sol.wrench[2]:8.4f} {sol.wrench[4]:10.4f} "
                f"{sol.status.name:>10s} {sol.iterations:3d}"
            )
            shapes[case].append(sol.backbone())
    png = out / "shapes.png"
    _plot_shapes(shapes, pulls, design.name, args, png)
    print(f"Plot: {png}")
    return EXIT_OK if failed == 0 else EXIT_FAILED


def _plot_shapes(
    shapes: dict[str, list[FloatArray]], pulls: FloatArray, name: str, args: argparse.Namespace, png: Path
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 6))
    cmap = plt.get_cmap("viridis")
    for k, p in enumerate(pulls):
        c = cmap(k / max(len(pulls) - 1, 1))
        f, w = shapes["free"][k], shapes["loaded"][k]
        ax.plot(f[:, 0], f[:, 2], color=c, lw=1.5, label=f"{p:.2f} mm" if k % 2 == 0 else None)
        ax.plot(w[:, 0], w[:, 2], color=c, lw=1.0, ls="--")
    ax.set_aspect("equal")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("z [mm]")
    ax.set_title(f"{name}: free (solid) and {args.weight_g:g} g at s_c = {args.s_c} mm (dashed)")
    ax.legend(title="cable pull", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)


def _scores(session_path: str | Path, names: Sequence[str]) -> dict[str, dict[str, float]]:
    """Accuracy of each estimate set against the session's ground truth (if it has one)."""
    from ..metrics import Truth, accuracy
    from ..session import read_estimates, read_session

    s = read_session(session_path)
    if s.truth is None:
        return {}
    tr = s.truth
    from ..design import loads_design

    R = loads_design(s.design_toml, "session").ft_sensor.rotation
    truth = Truth(tr.t, tr.contact_force @ R, np.nan_to_num(tr.s_c), tr.in_contact, tr.tip_pose[:, :3])
    out = {}
    for name in names:
        e = read_estimates(session_path, name)
        tip = e.extra.get("tip_pos", np.full((len(e.t), 3), np.nan))
        inc = e.extra.get("in_contact", np.ones(len(e.t), bool)).astype(bool)
        out[name] = accuracy(e.t, e.mean, e.cov, inc, tip, truth)
    return out
