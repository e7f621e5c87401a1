"""A small synthetic session generator for estimator tests (independent of the twin).

The mechanics is solved in displacement mode at 200 Hz and interpolated to the sensor rates;
noise follows the sensor presets.  Returns time-ordered samples and the truth.
"""

from __future__ import annotations

import numpy as np

from bayes_proprio.mechanics.chain import ChainModel
from bayes_proprio.samples import Sample, Stream


def stream(
    design,
    duration=3.0,
    pull=1.5,
    contacts=(),
    onset=1.5,
    ramp=1.0,
    seed=0,
    noise=True,
    antagonist=-0.9,
    hold_after=None,
    walk=None,
):
    """contacts: list of (force (3,), s_c, side[, onset]) (a contact's own onset [s], default
    ``onset``).  Cable pulled 0 -> pull over ``ramp`` s, then held.

    walk: optional ``(sigma_force (3,) [N/sqrt(s)], sigma_s_c [mm/sqrt(s)])``: from the onset on,
    the first contact's force and location walk as the filter's process model says (Brownian at
    the truth's 200 Hz, seeded by ``seed``).
    """
    rng = np.random.default_rng(seed)
    truth = ChainModel(design)
    ts = np.arange(0.0, duration, 1 / 200)
    p = np.minimum(ts / ramp, 1.0) * pull
    D = np.column_stack([p, antagonist * p])
    on = ts >= onset
    K = max(len(contacts), 1)
    F = np.zeros((len(ts), K, 3))
    S = np.zeros((len(ts), K))
    side = np.ones((len(ts), K))
    for k, (f, s, sd, *_) in enumerate(contacts):
        F[:, k] = f
        S[:, k] = s
        side[:, k] = sd
    if walk is not None and contacts:
        dt = ts[1] - ts[0]
        steps = rng.normal(0.0, 1.0, (len(ts), 4)) * np.sqrt(dt) * np.r_[np.broadcast_to(walk[0], (3,)), walk[1]]
        steps[: np.argmax(on) + 1] = 0.0
        path = np.cumsum(steps, axis=0)
        F[:, 0] += path[:, :3]
        S[:, 0] += path[:, 3]
    inc = (
        np.column_stack([ts >= (c[3] if len(c) > 3 else onset) for c in contacts])
        if contacts
        else np.zeros((len(ts), 1), bool)
    )
    b = truth.solve_displacement_batch(D, F, S, in_contact=inc, side=side)
    if not b.converged.all():
        raise RuntimeError("synthetic truth did not converge")

    def interp(tq, Y):
        return np.column_stack([np.interp(tq, ts, Y[:, k]) for k in range(Y.shape[1])])

    t_ft, t_T, t_E = (
        np.arange(0, duration, 1 / 7000),
        np.arange(0, duration, 1 / 1600),
        np.arange(0, duration, 1 / 1000),
    )
    W = interp(t_ft, b.wrench)
    T = interp(t_T, b.tensions)
    E = interp(t_E, b.displacements)
    if noise:
        W = W + rng.normal(0, 1, W.shape) * np.array([0.006] * 3 + [0.03] * 3)
        W[:, :3] = np.round(W[:, :3] * 320) / 320
        W[:, 3:] = np.round(W[:, 3:] * 64) / 64
        T = T + rng.normal(0, 0.02, T.shape)
        E = np.round(E / 1e-4) * 1e-4
    samples = (
        [Sample(Stream.WRENCH, t, v) for t, v in zip(t_ft, W)]
        + [Sample(Stream.TENSION, t, v) for t, v in zip(t_T, T)]
        + [Sample(Stream.DISPLACEMENT, t, v) for t, v in zip(t_E, E)]
    )
    samples.sort(key=lambda s: (s.t, s.stream.value))
    tip = np.array([b[i].tip_position() for i in range(len(ts))])
    return samples, dict(
        t=ts,
        batch=b,
        tip=tip,
        in_contact=on if contacts else np.zeros(len(ts), bool),
        force=F.sum(axis=1),
        s_c=S[:, 0],
        interp=interp,
    )


def write_session(path, design, samples) -> None:
    """Write ``samples`` (every stream they hold) into a new session file at ``path``."""
    from bayes_proprio.session import SessionWriter

    with SessionWriter(path, design.n_cables, design.toml_text, design.name) as w:
        for st in Stream:
            rows = [s for s in samples if s.stream is st]
            if rows:
                w.append_block(st, np.array([s.t for s in rows]), np.array([s.values for s in rows]))
