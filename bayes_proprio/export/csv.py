"""Writing a session as plain CSV files (the session's own units: s, mm, N, N*mm).

The sensor streams go out in the layout :func:`bayes_proprio.session.import_csv` reads
(``wrench.csv``: ``t,Fx,Fy,Fz,Tx,Ty,Tz,seq,flags``; ``tension.csv``: ``t,T0..,seq,flags``;
``displacement.csv``: ``t,d0..,seq,flags``; ``tip_pose.csv``: ``t,x,y,z,qw,qx,qy,qz,seq,flags``),
in recording order, so a CSV export imports back into the same streams.  Each estimate set
``<name>`` goes into ``estimates_<name>.csv``: ``t``, the state mean (its labels as headers),
the standard deviations (``std <label>``) and every stored per-time array (``in_contact``,
``nis``, ``nis_dof``, ``nis_mismatch``, ``tip_pos_0..2``, the flattened ``tip_cov_0..8``, ...).
A simulated session's ground truth goes into ``truth.csv`` (``t, in_contact, s_c, Fx, Fy, Fz``
in the F/T sensor frame, the tip pose ``x, y, z, qw, qx, qy, qz``, ``eta_<i>``; no backbone).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..errors import InputError
from ..samples import Stream

if TYPE_CHECKING:
    from ..session import Estimates, Session

__all__ = ["write_csv", "stream_headers"]


def stream_headers(stream: Stream, n_cables: int) -> list[str]:
    """The value columns of a stream's CSV (the names :func:`import_csv` expects)."""
    if stream is Stream.WRENCH:
        return ["Fx", "Fy", "Fz", "Tx", "Ty", "Tz"]
    if stream is Stream.TENSION:
        return [f"T{i}" for i in range(n_cables)]
    if stream is Stream.DISPLACEMENT:
        return [f"d{i}" for i in range(n_cables)]
    return ["x", "y", "z", "qw", "qx", "qy", "qz"]


def _write(path: Path, header: list[str], cols: list[np.ndarray], fmts: list[str], comment: str) -> int:
    n = len(cols[0]) if cols else 0
    with open(path, "w", encoding="utf-8", newline="\n") as f:
        f.write(f"# {comment}\n")
        f.write(",".join(header) + "\n")
        if n:
            data = np.column_stack([np.asarray(c, dtype=float) for c in cols])
            np.savetxt(f, data, delimiter=",", fmt=fmts)
    return n


def write_csv(
    out: str | Path, session: Session, estimates: Sequence[Estimates], streams: bool = True, truth: bool = True
) -> dict[str, int]:
    """Write the streams, ``estimates`` (a list of :class:`~bayes_proprio.session.Estimates`) and
    (``truth``, when the session has it) the ground truth as CSV files into the new or empty
    folder ``out``; returns the rows per file.

    Raises
    ------
    InputError
        ``out`` is a file or a folder that is not empty.
    """
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InputError(f"{out} exists and is not an empty folder; remove it or pass another --out")
    out.mkdir(parents=True, exist_ok=True)
    counts: dict[str, int] = {}
    if streams:
        for s, sd in session.streams.items():
            if not len(sd):
                continue
            h = stream_headers(s, session.n_cables)
            cols = [sd.t] + [sd.values[:, j] for j in range(sd.values.shape[1])] + [sd.seq, sd.flags]
            fmts = ["%.9f"] + ["%.10g"] * sd.values.shape[1] + ["%d", "%d"]
            name = f"{s.value}.csv"
            counts[name] = _write(
                out / name,
                ["t"] + h + ["seq", "flags"],
                cols,
                fmts,
                f"{session.path.name} stream {s.value}; units s, {sd.units}",
            )
    tr = session.truth if truth else None
    if tr is not None and len(tr):
        nc = tr.eta.shape[1]
        header = ["t", "in_contact", "s_c", "Fx", "Fy", "Fz", "x", "y", "z", "qw", "qx", "qy", "qz"] + [
            f"eta_{i}" for i in range(nc)
        ]
        cols = (
            [tr.t, tr.in_contact, tr.s_c]
            + [tr.contact_force[:, j] for j in range(3)]
            + [tr.tip_pose[:, j] for j in range(7)]
            + [tr.eta[:, j] for j in range(nc)]
        )
        counts["truth.csv"] = _write(
            out / "truth.csv",
            header,
            cols,
            ["%.9f", "%d"] + ["%.10g"] * (len(cols) - 2),
            f"{session.path.name} ground truth; units s, 1, mm, N (F/T sensor frame), "
            "mm and quaternion w x y z (base frame), 1",
        )
    for e in estimates:
        std = np.sqrt(np.clip(np.einsum("nii->ni", e.cov), 0.0, None))
        header = ["t"] + list(e.labels) + [f"std {lab}" for lab in e.labels]
        cols = [e.t] + [e.mean[:, j] for j in range(e.mean.shape[1])] + [std[:, j] for j in range(std.shape[1])]
        for key in sorted(e.extra):
            a = np.asarray(e.extra[key])
            flat = a.reshape(len(a), -1)
            if flat.shape[1] == 1 and a.ndim == 1:
                header.append(key)
                cols.append(flat[:, 0])
            else:
                header += [f"{key}_{j}" for j in range(flat.shape[1])]
                cols += [flat[:, j] for j in range(flat.shape[1])]
        if any("," in h for h in header):
            raise InputError(f"estimates {e.name!r}: a label holds a comma ({header}); CSV headers cannot")
        name = f"estimates_{e.name}.csv"
        counts[name] = _write(
            out / name,
            header,
            cols,
            ["%.9f"] + ["%.10g"] * (len(cols) - 1),
            f"{session.path.name} estimates {e.name}; units in the headers, meta {e.meta}",
        )
    return counts
