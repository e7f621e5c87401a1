"""Spacer-disk robots: the chain against exact beams, the disk-normal conventions, the Rao grid.

``python -m benchmarks.bench_tdcr [--quick]`` prints three tables and a JSON line:

* *elastica* - tip error of the BCM chain against an exact elastica chain with straight tendon
  spans between thin disks (``tests/tdcr_reference.py``), 4 spans of the Rao et al. 2021 rod,
  for 1, 2 and 4 BCM elements per span;
* *conventions* - tip distance between the ``"full"`` and ``"in_plane"`` disk-normal
  conventions on the ``rao2021_tdcr`` preset, from a plain tendon bend to near buckling;
* *grid* - the planar benchmark's load grid on the preset (tendon tensions 0-4 N on both
  segments, tip forces and moments): how many solves converge, and their rate (one core).
"""

from __future__ import annotations

import argparse
import math
import sys
import textwrap
import time

import numpy as np

from bayes_proprio.design import load_preset, loads_design
from bayes_proprio.mechanics.chain import ChainModel

from ._common import emit, machine

E, R_ROD = 54000.0, 0.7
EI, EA = E * math.pi * R_ROD**4 / 4.0, E * math.pi * R_ROD**2


def _four_spans(elements: int):
    cables = "".join(
        textwrap.dedent(f"""
        [[cables]]
        offset = {o}
        diameter = 0.3
        modulus = 100000.0
        unloaded_length = 500.0
        friction = 0.0
    """)
        for o in (10.0, -10.0)
    )
    return loads_design(
        textwrap.dedent(f"""
        name = "tdcr4"
        outer_diameter = 1.4
        tip_length = 0.0
        contact_radius = 0.0
        [disks]
        radius = 12.0
        [material]
        E_A = {E}
        E_M = {E}
        [section]
        kind = "tube"
        outer_diameter = 1.4
        [[joints]]
        count = 4
        channel_length = 0.0
        beam_length = 20.0
        elements = {elements}
    """)
        + cables,
        "tdcr4",
    )


CASES = [
    ("tendon 3 N", [3.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]),
    ("tendon 2 N + tip F, M", [2.0, 0.0], [0.3, 0.0, -0.2], [0.0, 20.0, 0.0]),
    ("tendon 1.5 N + compressive 0.5 N", [0.0, 1.5], [0.0, 0.0, -0.5], [0.0, 0.0, 0.0]),
]


def elastica_table() -> dict:
    sys.path.insert(0, ".")
    from tests.tdcr_reference import solve_elastica_chain

    ref = [solve_elastica_chain(20.0, EI, EA, 4, [(10.0, T[0], 4), (-10.0, T[1], 4)], F, M)[0] for _, T, F, M in CASES]
    out = {}
    print("elastica chain (4 spans x 20 mm): max tip error [um]")
    for el in (1, 2, 4):
        m = ChainModel(_four_spans(el))
        errs = []
        for (_name, T, F, M), tip in zip(CASES, ref):
            sol = m.solve_force(T, tip_force=F, tip_moment=M)
            errs.append(1e3 * float(np.abs(sol.tip[:2] - tip[:2]).max()) if sol.converged else float("nan"))
        out[el] = errs
        print(f"  {el} element(s)/span  " + "  ".join(f"{n}: {e:.3f}" for (n, *_), e in zip(CASES, errs)))
    return out


def conventions_table() -> dict:
    d = load_preset("rao2021_tdcr")
    full, inpl = ChainModel(d, max_iterations=200), ChainModel(d, disk_normal="in_plane", max_iterations=200)
    rows: list[tuple[str, list[float], list[float]]] = [
        ("seg1 2 N", [2.0, 0, 0, 0], [0, 0, 0]),
        ("both 4 N", [4.0, 0, 4.0, 0], [0, 0, 0]),
        ("both 4 N, F_z -0.1 N", [4.0, 0, 4.0, 0], [0, 0, -0.1]),
        ("both 4 N, F_z -0.2 N", [4.0, 0, 4.0, 0], [0, 0, -0.2]),
    ]
    out = {}
    print("disk-normal conventions on rao2021_tdcr: tip bend [deg], |tip_full - tip_in_plane| [mm]")
    for name, T, F in rows:
        a, b = full.solve_force(T, tip_force=F), inpl.solve_force(T, tip_force=F)
        gap = float(np.linalg.norm(a.tip[:2] - b.tip[:2])) if a.converged and b.converged else float("nan")
        out[name] = gap
        print(f"  {name:24s} bend {math.degrees(a.tip[2]):7.1f}   gap {gap:.6f}")
    return out


def grid(quick: bool) -> dict:
    d = load_preset("rao2021_tdcr")
    res = {}
    levels = (0.0, 4.0) if quick else (0.0, 1.0, 2.0, 3.0, 4.0)
    forces = [(0, 0, 0), (0.1, 0, 0), (-0.1, 0, 0), (0, 0, -0.1), (0, 0, 0.5), (0.2, 0, -0.1)]
    moments = [(0, 0, 0), (0, 20.0, 0), (0, -20.0, 0)]
    print("Rao planar grid on rao2021_tdcr")
    for conv in ("full", "in_plane"):
        m = ChainModel(d, disk_normal=conv, max_iterations=200)
        n = ok = 0
        t0 = time.perf_counter()
        for t1 in levels:
            for t2 in levels:
                for f in forces:
                    for mo in moments:
                        sol = m.solve_force([t1, 0.0, t2, 0.0], tip_force=f, tip_moment=mo)
                        n += 1
                        ok += bool(sol.converged and sol.bcm_in_range)
        dt = time.perf_counter() - t0
        res[conv] = dict(cases=n, converged=ok, solves_per_s=n / dt)
        print(f"  {conv:9s} {ok}/{n} converged, {n / dt:.0f} solves/s")
    return res


def run(quick: bool = False) -> dict:
    ChainModel(load_preset("rao2021_tdcr")).solve_force([1.0, 0.0, 0.0, 0.0])  # compile
    return {
        "elastica_tip_error_um": elastica_table(),
        "convention_gap_mm": conventions_table(),
        "grid": grid(quick),
        "quick": quick,
        "machine": machine(),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=None, help="folder for the JSON figures (default out/bench)")
    args = ap.parse_args(argv)
    print(emit("tdcr", run(args.quick), args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
