"""Fuzz cases of ``bench robustness``: mutated inputs for every reader and loader.

Each target takes one mutated input and returns ``"ok"`` (accepted), ``"error"`` (refused
with one of the project's errors) or ``"silent_wrong"`` (accepted but wrong, checked where a
reference exists); anything else it raises is a crash, counted by type.
"""

from __future__ import annotations

import random
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np

from bayes_proprio.errors import BayesProprioError

# ---------------------------------------------------------------------------------- mutation
_TOKENS = [
    b"nan",
    b"inf",
    b"-inf",
    b"1e308",
    b"-1e400",
    b"99999999999999999999",
    b"\xff",
    b"\xc3(",
    b"\x00",
    b"[",
    b"]",
    b"{",
    b"}",
    b"=",
    b",",
    b"\n",
    b'"',
    b"'",
    b"#",
    b"1979-05-27T07:32:00Z",
    b"07:32:00",
    b"true",
    b"[[joints]]",
    b"[[cables]]",
    b"0",
    b"-1",
    b"1e-320",
    b"\r\n",
    b"\t",
    b"  ",
    b"abc",
]


def mutate(data: bytes, rng: random.Random, n_max: int = 6) -> bytes:
    """Flip, insert, delete, duplicate or replace a few pieces of ``data``."""
    b = bytearray(data)
    for _ in range(rng.randint(1, n_max)):
        op = rng.random()
        i = rng.randrange(len(b) + 1) if b else 0
        if op < 0.25 and b:
            j = min(len(b) - 1, i)
            b[j] ^= 1 << rng.randrange(8)
        elif op < 0.5:
            b[i:i] = rng.choice(_TOKENS)
        elif op < 0.65 and b:
            del b[i : i + rng.randint(1, 20)]
        elif op < 0.8 and b:
            j = rng.randrange(len(b))
            b[i:i] = b[j : j + rng.randint(1, 40)]
        else:
            # replace a number-looking run with a token
            j = i
            while j < len(b) and chr(b[j]) in "0123456789.-+e":
                j += 1
            b[i:j] = rng.choice(_TOKENS)
    return bytes(b)


def _outcome(fn: Callable[[], object]) -> str:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            fn()
    except BayesProprioError:
        return "error"
    return "ok"


# ---------------------------------------------------------------------------------- targets
class Targets:
    """The fuzz targets and their seed inputs; files go to a temporary folder."""

    def __init__(self, tmp: Path) -> None:
        from bayes_proprio.design import load_preset
        from bayes_proprio.twin import load_scenario

        self.tmp = tmp
        self.design_text = load_preset("ncr_3p5mm").toml_text.encode()
        self.scenario_text = load_scenario("weight_steps").toml_text.encode()
        rng = np.random.default_rng(0)
        rows = [f"{i * 0.001:.3f},{i}," + ",".join(f"{x:.4f}" for x in rng.normal(size=6)) for i in range(40)]
        self.csv_text = ("# exported\nt,seq,Fx,Fy,Fz,Tx,Ty,Tz\n" + "\n".join(rows) + "\n").encode()
        self.tension_text = ("t,T0,T1\n" + "\n".join(f"{i * 0.002:.3f},1.0,2.0" for i in range(20)) + "\n").encode()

    def design(self, rng: random.Random) -> str:
        from bayes_proprio.design import load_design

        p = self.tmp / "d.toml"
        p.write_bytes(mutate(self.design_text, rng))
        return _outcome(lambda: _check_design(load_design(p)))

    def scenario(self, rng: random.Random) -> str:
        from bayes_proprio.twin import load_scenario

        p = self.tmp / "s.toml"
        p.write_bytes(mutate(self.scenario_text, rng))
        return _outcome(lambda: load_scenario(p))

    def csv(self, rng: random.Random) -> str:
        from bayes_proprio.samples import SampleFlag, Stream
        from bayes_proprio.session import import_csv, read_session

        w, t = self.tmp / "wrench.csv", self.tmp / "tension.csv"
        w.write_bytes(mutate(self.csv_text, rng))
        t.write_bytes(mutate(self.tension_text, rng, 2) if rng.random() < 0.3 else self.tension_text)
        out = self.tmp / "csv.h5"

        def run() -> None:
            import_csv({"wrench": w, "tension": t}, out, "name = 'x'\n", "x", overwrite=True)
            ses = read_session(out)
            wr = ses.streams[Stream.WRENCH]
            # silent wrong: a stored value that is not finite must carry the NAN flag, and a
            # seq must never be the int64 minimum of an overflow
            bad = ~np.isfinite(wr.values).all(axis=1) & ((wr.flags & np.uint16(SampleFlag.NAN)) == 0)
            if bad.any() or (wr.seq == np.iinfo(np.int64).min).any():
                raise _SilentWrong()

        try:
            return _outcome(run)
        except _SilentWrong:
            return "silent_wrong"

    def rdt(self, rng: random.Random) -> str:
        from bayes_proprio.drivers.netft import RECORD, NetFTDriver

        drv = NetFTDriver("127.0.0.1", 49152)
        seqs = list(range(1, 200))
        n_stray = 0
        for k in range(len(seqs)):
            r = rng.random()
            if r < 0.03:
                seqs[k] = rng.randrange(2**32)
                n_stray += 1
            elif r < 0.06 and k:
                seqs[k], seqs[k - 1] = seqs[k - 1], seqs[k]
        out = []
        for s in seqs:
            if rng.random() < 0.05:
                data = bytes(rng.randrange(256) for _ in range(rng.choice([0, 1, 35, 36, 37, 72])))
            else:
                data = RECORD.pack(s, s, 0, *(rng.randrange(-(2**31), 2**31) for _ in range(6)))
            smp = drv.decode(data, 0.0)
            if smp is not None:
                out.append(smp)
        d = drv.sequence.dropped
        # silent wrong: negative or impossible loss counts (a stray must not add ~2**31)
        if d < 0 or d > len(seqs) + 16 or any(not np.isfinite(s.values).all() for s in out):
            return "silent_wrong"
        return "ok"

    def session(self, rng: random.Random, src: Path, ref: dict) -> str:
        """Truncate or bit-flip a session file, then read and recover it."""
        from bayes_proprio.samples import Stream
        from bayes_proprio.session import read_estimates, read_session, recover_session

        data = bytearray(src.read_bytes())
        cut = rng.random() < 0.5
        if cut:
            data = data[: rng.randrange(len(data))]
        else:
            for _ in range(rng.randint(1, 8)):
                i = rng.randrange(len(data))
                data[i] ^= 1 << rng.randrange(8)
        p = self.tmp / "fuzzed.h5"
        p.write_bytes(bytes(data))

        def run() -> None:
            ses = read_session(p)
            if cut:  # a cut file must give an exact prefix of every stream, never zeros
                for s, full in ref.items():
                    got = ses.streams[Stream(s)].values
                    if got.shape[0] > full.shape[0] or not np.array_equal(got, full[: got.shape[0]]):
                        raise _SilentWrong()
            for name in ses.estimates:
                try:
                    read_estimates(p, name)
                except BayesProprioError:
                    pass
            if rng.random() < 0.25:
                recover_session(p, self.tmp / "recovered.h5", overwrite=True)

        try:
            return _outcome(run)
        except _SilentWrong:
            return "silent_wrong"


class _SilentWrong(Exception):
    pass


def _check_design(d) -> None:
    """A design that loads must hold only finite numbers where it has tables."""
    for c in d.cables:
        if not np.isfinite(c.compliance).all() or not np.isfinite(c.exit_direction).all():
            raise _SilentWrong()


def reference_session(tmp: Path) -> tuple[Path, dict]:
    """A small session (1 s, 7 kHz wrench, /twin and estimates) and its stream values."""
    from bayes_proprio.samples import Stream
    from bayes_proprio.session import Attachment, SessionWriter, write_estimates

    rng = np.random.default_rng(2)
    p = tmp / "ref.h5"
    tw = np.arange(0, 1.0, 1 / 7000)
    wr = rng.normal(size=(tw.size, 6))
    tt = np.arange(0, 1.0, 1 / 1600)
    te = rng.normal(size=(tt.size, 2))
    with SessionWriter(
        p,
        2,
        "name = 'x'\n",
        "x",
        background_flush=False,
        fsync=False,
        overwrite=True,
        attachments={"twin": Attachment({"k": "v"}, {"w": wr[::7]})},
    ) as w:
        w.append_block(Stream.WRENCH, tw, wr)
        w.append_block(Stream.TENSION, tt, te)
    n = 100
    write_estimates(p, "ukf", np.linspace(0, 2, n), np.ones((n, 3)), np.tile(np.eye(3), (n, 1, 1)), ["a", "b", "c"])
    return p, {"wrench": wr, "tension": te}


def run_cases(kind: str, start: int, stop: int, seed: int, report: Callable[[int, str], None]) -> None:
    """Run cases ``start..stop-1`` of ``kind``; ``report(i, outcome or 'crash:<Type>')`` each."""
    shm = Path("/dev/shm")  # a memory file system: the importers' fsync costs nothing there
    with tempfile.TemporaryDirectory(prefix="bp-fuzz-", dir=shm if shm.is_dir() else None) as d:
        tmp = Path(d)
        tg = Targets(tmp)
        src, ref = reference_session(tmp) if kind == "session" else (None, None)
        for i in range(start, stop):
            rng = random.Random(f"{seed}:{kind}:{i}")
            try:
                out = tg.session(rng, src, ref) if src is not None and ref is not None else getattr(tg, kind)(rng)
            except Exception as exc:  # noqa: BLE001 - a crash is what we count
                out = f"crash:{type(exc).__name__}"
            report(i, out)


if __name__ == "__main__":  # a child process of bench robustness: one line per case
    import sys

    kind, a, b, seed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
    run_cases(kind, a, b, seed, lambda i, out: print(i, out, flush=True))
