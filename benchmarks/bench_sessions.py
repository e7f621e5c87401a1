"""``bayes-proprio bench sessions``: simulated generation speed and session read/write throughput.

A 60 s ``free_bending`` session of the twin at full sensor rates (F/T 7 kHz, tension 1.6 kHz,
encoder 1 kHz, tracker 30 Hz) is generated, written to a session file and read back.  Targets
(issue 3): generate in under 60 s, read back in under 1 s.  The last line is JSON with
``generate_60s_s`` and ``read_60s_s``; ``estimates_rewrite_s`` is the time to add a 100 Hz
estimate set (which rewrites the file).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from bayes_proprio.session import read_session, write_estimates
from bayes_proprio.twin import load_scenario, simulate

from ._common import emit, machine, print_figures

TARGETS = {"generate_60s_s": 60.0, "read_60s_s": 1.0}


def run(quick: bool = False) -> dict:
    duration = 6.0 if quick else 60.0
    sc = load_scenario("free_bending")
    simulate(sc, duration_s=1.0)  # compile
    t0 = time.perf_counter()
    res = simulate(sc, duration_s=duration)
    t_gen = time.perf_counter() - t0
    n_samples = sum(len(r) for r in res.streams.values())
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "bench.h5"
        t0 = time.perf_counter()
        res.write(path)
        t_write = time.perf_counter() - t0
        size_mb = path.stat().st_size / 1e6
        t0 = time.perf_counter()
        s = read_session(path)
        t_read = time.perf_counter() - t0
        n_read = sum(len(v.t) for v in s.streams.values())
        # adding estimates rewrites the file atomically (docs/session-format.md, Attachments)
        n_est = int(duration * 100)
        t0 = time.perf_counter()
        write_estimates(
            path,
            "bench",
            np.linspace(0, duration, n_est),
            np.zeros((n_est, 7)),
            np.tile(np.eye(7), (n_est, 1, 1)),
            [f"x{i}" for i in range(7)],
        )
        t_rewrite = time.perf_counter() - t0
    if n_read != n_samples:
        raise RuntimeError(f"read back {n_read} samples of {n_samples} written")
    scale = 60.0 / duration
    fig: dict[str, Any] = {
        "duration_s": duration,
        "quick": quick,
        "machine": machine(),
        "samples": n_samples,
        "generate_s": t_gen,
        "write_s": t_write,
        "read_s": t_read,
        "file_mb": size_mb,
        "generate_samples_per_s": n_samples / t_gen,
        "write_mb_per_s": size_mb / t_write,
        "read_mb_per_s": size_mb / t_read,
        "estimates_rewrite_s": t_rewrite,
        # for --quick, the 60 s figures are extrapolated linearly (and say so)
        "generate_60s_s": t_gen * scale,
        "read_60s_s": t_read * scale,
        "extrapolated": quick,
        "targets": TARGETS,
    }
    fig["targets_met"] = all(fig[k] <= v for k, v in TARGETS.items())
    return fig


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bayes-proprio bench sessions", description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="6 s of data, extrapolated (the test suite)")
    p.add_argument("--out", default=None, help="folder for the JSON figures (default: out/bench)")
    a = p.parse_args(argv)
    fig = run(a.quick)
    print_figures(
        fig,
        (
            "samples",
            "generate_s",
            "write_s",
            "read_s",
            "file_mb",
            "generate_samples_per_s",
            "write_mb_per_s",
            "read_mb_per_s",
            "generate_60s_s",
            "read_60s_s",
        ),
        TARGETS,
        lower_is_better=True,
    )
    print(emit("sessions", fig, a.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
