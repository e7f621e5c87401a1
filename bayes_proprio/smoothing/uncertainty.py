r"""95% bounds of the tip position and the backbone shape from the state's marginal covariance.

The shape is a nonlinear function of the state through the chain solve,
``p = g(x; T)`` (tip position and the design nodes, base frame, mm).  Its covariance is
propagated from the smoother's marginal ``(x_hat, P)`` of each keyframe by either

* the **unscented transform** (default; Julier & Uhlmann 2004) with the Merwe scaled sigma
  points of the online UKF (filterpy's :class:`~filterpy.kalman.MerweScaledSigmaPoints`,
  ``alpha = 0.5, beta = 2, kappa = 0``):

  .. math::  \mathcal X_0 = \hat x,\quad \mathcal X_{\pm i} = \hat x \pm \big(\sqrt{(n+\lambda) P}\big)_i,
             \qquad P_p = \sum_i W^c_i (g(\mathcal X_i) - \bar p)(\cdot)^T ,

* or **first order** (``method="linear"``): ``P_p = J P J^T`` with ``J = dg/dx`` by forward
  differences (steps 1e-4 N, 1e-3 mm, 1e-4, inwards at a bound);
* or **first order at the smoother's last linearisation** (``method="linearization"``, the
  smoother's default): the measurement factor's last Jacobian solve holds the shapes at
  ``x_lin`` and ``x_lin + h_i e_i``, so ``J`` costs no solve, and
  ``g(x_hat) ~ g(x_lin) + J (x_hat - x_lin)`` (``x_hat - x_lin`` is about iSAM2's
  relinearisation threshold).  Keyframes without one, or farther than ``max_offset`` from
  it (after a chain failure, a friction flip), fall back to ``"linear"``.

The shape depends on the measured tensions too (the model's input): their noise (the block
mean's ``sigma_T^2 / n_T``) adds ``J_T Sigma_T J_T^T`` to first order and augments the sigma
points in the unscented transform.  Without it the tip bounds of a contact-free robot, whose
state is known almost exactly, would miss the tension noise's effect on the shape.

All sigma points (or perturbed states) of all keyframes are solved in one batched chain call.
The reported position is ``g(x_hat)`` (the shape of the mean state, as the online estimates);
the bounds are ``g(x_hat) +- 1.96 sqrt(diag P_p)`` per coordinate.  A keyframe whose solves
did not all converge gets NaN bounds and is flagged in :attr:`ShapeBounds.failed`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints

from ..errors import InputError, ShapeError
from ..factors.measurement import BCMLinearization
from ..mechanics.chain import ChainBatch, ChainModel
from ..models.measurement import MeasurementModel

__all__ = ["ShapeBounds", "planar_nodes_batch", "propagate_shape"]

Z95 = 1.959963984540054


@dataclass
class ShapeBounds:
    """Tip and backbone-node positions with 95% bounds, per keyframe (base frame, mm).

    Attributes
    ----------
    tip : (K, 3)   tip position of the mean state
    tip_cov : (K, 3, 3)   its covariance [mm^2]
    tip_lo95, tip_hi95 : (K, 3)
    nodes : (K, P, 3)   design nodes of the mean state (base, element tips, robot tip)
    nodes_lo95, nodes_hi95 : (K, P, 3)
    failed : (K,) bool   some chain solve did not converge (bounds NaN)
    method : str
    """

    tip: np.ndarray
    tip_cov: np.ndarray
    tip_lo95: np.ndarray
    tip_hi95: np.ndarray
    nodes: np.ndarray
    nodes_lo95: np.ndarray
    nodes_hi95: np.ndarray
    failed: np.ndarray
    method: str


def planar_nodes_batch(chain: ChainModel, Q: np.ndarray) -> np.ndarray:
    """:meth:`ChainModel.planar_nodes` for a batch: ``(x, z, phi)`` of every node, (B, n_el + 2, 3)."""
    Q = np.asarray(Q, dtype=float)
    if Q.ndim != 3 or Q.shape[1:] != (chain.n_elements, 3):
        raise ShapeError(f"q must have shape (B, {chain.n_elements}, 3), got {Q.shape}")
    el = chain._el  # (n_el, >=2): element beam length and straight channel before it
    B = Q.shape[0]
    out = np.zeros((B, chain.n_elements + 2, 3))
    x = np.zeros(B)
    z = np.zeros(B)
    ph = np.zeros(B)
    for j in range(chain.n_elements):
        L, pre = el[j, 0], el[j, 1]
        c, s = np.cos(ph), np.sin(ph)
        x, z = x + s * pre, z + c * pre
        r, zz = Q[:, j, 0] * L, L * (1.0 + Q[:, j, 2])
        x, z, ph = x + c * r + s * zz, z - s * r + c * zz, ph + Q[:, j, 1]
        out[:, j + 1, 0], out[:, j + 1, 1], out[:, j + 1, 2] = x, z, ph
    tl = chain.design.tip_length
    out[:, -1, 0], out[:, -1, 1], out[:, -1, 2] = x + np.sin(ph) * tl, z + np.cos(ph) * tl, ph
    return out


def _positions(chain: ChainModel, q: np.ndarray) -> np.ndarray:
    """Node positions (B, P, 3) in the base frame: (x, 0, z)."""
    n = planar_nodes_batch(chain, q)
    return np.stack([n[..., 0], np.zeros(n.shape[:2]), n[..., 1]], axis=-1)


def _sqrt_psd(P: np.ndarray) -> np.ndarray:
    """Lower Cholesky factors of (K, n, n) covariances; eigenvalues clipped at 0 where needed."""
    P = 0.5 * (P + np.swapaxes(P, 1, 2))
    try:
        return np.linalg.cholesky(P)
    except np.linalg.LinAlgError:
        w, V = np.linalg.eigh(P)
        L: np.ndarray = V * np.sqrt(np.maximum(w, 0.0))[:, None, :]
        return L


def _first_order(
    P: np.ndarray,
    X: np.ndarray,
    mean: np.ndarray,
    cov: np.ndarray,
    PT: np.ndarray | None = None,
    tension_step: float = 1.0,
    tension_cov: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nodes at ``mean`` and their (co)variances to first order.

    ``P`` (K, n+1, Pn, 3): shapes at the states ``X`` (K, n+1, n) = ``x_0`` and ``x_0 + h_i e_i``;
    ``PT`` (K, n_cab, Pn, 3): shapes at ``x_0`` with tension ``a`` raised by ``tension_step``.
    """
    H = np.einsum("kii->ki", X[:, 1:, :] - X[:, :1, :])  # (K, n) the steps
    J = (P[:, 1:] - P[:, :1]) / H[:, :, None, None]  # (K, n, Pn, 3): d pos / d x_i
    nodes = P[:, 0] + np.einsum("kipc,ki->kpc", J, mean - X[:, 0])
    var = np.einsum("kipc,kij,kjpc->kpc", J, cov, J)
    Jt = J[:, :, -1, :]
    tip_cov = np.einsum("kic,kij,kjd->kcd", Jt, cov, Jt)
    if PT is not None and tension_cov is not None:
        JT = (PT - P[:, :1]) / tension_step  # (K, n_cab, Pn, 3): d pos / d T_a
        var = var + np.einsum("kapc,kab,kbpc->kpc", JT, tension_cov, JT)
        JTt = JT[:, :, -1, :]
        tip_cov = tip_cov + np.einsum("kac,kab,kbd->kcd", JTt, tension_cov, JTt)
    return nodes, var, tip_cov


def _bounds(nodes: np.ndarray, var: np.ndarray, tip_cov: np.ndarray, failed: np.ndarray, method: str) -> ShapeBounds:
    sd = np.sqrt(np.maximum(var, 0.0))
    tip = nodes[:, -1]
    tsd = np.sqrt(np.maximum(np.diagonal(tip_cov, axis1=1, axis2=2), 0.0))
    return ShapeBounds(
        tip=tip,
        tip_cov=tip_cov,
        tip_lo95=tip - Z95 * tsd,
        tip_hi95=tip + Z95 * tsd,
        nodes=nodes,
        nodes_lo95=nodes - Z95 * sd,
        nodes_hi95=nodes + Z95 * sd,
        failed=failed,
        method=method,
    )


def propagate_shape(
    model: MeasurementModel,
    mean: np.ndarray,
    cov: np.ndarray,
    tensions: np.ndarray,
    in_contact: np.ndarray,
    method: str = "unscented",
    warm_q: np.ndarray | None = None,
    alpha: float = 0.5,
    beta: float = 2.0,
    kappa: float = 0.0,
    linearizations: Sequence[BCMLinearization | None] | None = None,
    tension_cov: np.ndarray | None = None,
    tension_step: float = 1e-3,
    max_offset: np.ndarray | None = None,
) -> ShapeBounds:
    """Tip and node positions of each keyframe's mean state, with 95% bounds.

    The shape depends on the state *and* on the measured tensions (the model's input), so the
    tensions' noise ``tension_cov`` adds ``J_T Sigma_T J_T^T`` (first order) or augments the
    sigma points (unscented).

    Parameters
    ----------
    model : MeasurementModel
    mean : (K, dim)   state means
    cov : (K, dim, dim)   marginal covariances
    tensions : (K, n_cab)   tensions [N]
    in_contact : (K,) bool
    method : {"unscented", "linear", "linearization"}
    warm_q : (K, n_el, 3), optional   warm start of each keyframe's solves (e.g. the last linearisation)
    alpha, beta, kappa : float   sigma-point parameters (unscented)
    linearizations : sequence of BCMLinearization or None, length K
        The measurement factors' caches (``method="linearization"``).
    tension_cov : (K, n_cab, n_cab), optional
        Covariance of the tensions [N^2] (the block mean's noise); None: tensions exact.
    tension_step : float
        Step of the tension derivatives [N] (first order).
    max_offset : (dim,), optional
        ``method="linearization"``: largest ``|x_hat - x_lin|`` per component for which the
        last linearisation is used; keyframes farther away (e.g. after a chain failure) are
        solved afresh (``"linear"``).  Default: no limit.
    """
    lay = model.layout
    mean = np.asarray(mean, float)
    cov = np.asarray(cov, float)
    K, n = mean.shape
    nc = lay.n_cables
    if n != lay.dim or cov.shape != (K, n, n):
        raise ShapeError(
            f"mean (K, {lay.dim}) and cov (K, {lay.dim}, {lay.dim}) expected, got {mean.shape}, {cov.shape}"
        )
    T = np.asarray(tensions, float)
    on = np.asarray(in_contact, bool)
    SigT = None if tension_cov is None else np.asarray(tension_cov, float)
    if SigT is not None and SigT.shape != (K, nc, nc):
        raise ShapeError(f"tension_cov must have shape ({K}, {nc}, {nc}), got {SigT.shape}")
    chain = model.chain
    Pn = chain.n_elements + 2
    if method == "linearization":
        if linearizations is None or len(linearizations) != K:
            raise InputError("method='linearization' needs one linearisation (or None) per keyframe")
        batches: dict[int, ChainBatch] = {}
        for i, lin in enumerate(linearizations):
            b = None if lin is None else lin.last_batch
            if b is not None and len(b) == n + 1:
                batches[i] = b
        have = np.array([i in batches for i in range(K)], bool)
        nodes = np.full((K, Pn, 3), np.nan)
        var = np.full_like(nodes, np.nan)
        tip_cov = np.full((K, 3, 3), np.nan)
        failed = np.zeros(K, bool)
        idx = np.flatnonzero(have)
        Xr = np.zeros((0, n + 1, n))
        if len(idx):
            Xr = np.stack(
                [
                    np.column_stack(
                        [
                            batches[int(i)].inputs["force"][:, 0, :],
                            batches[int(i)].inputs["s_c"][:, 0],
                            batches[int(i)].inputs["eta"],
                        ]
                    )
                    for i in idx
                ]
            )
            if max_offset is not None:
                near = np.all(np.abs(mean[idx] - Xr[:, 0]) <= np.asarray(max_offset, float), axis=1)
                have[idx[~near]] = False
                idx, Xr = idx[near], Xr[near]
        if len(idx):
            bs = [batches[int(i)] for i in idx]
            Q = np.concatenate([b.q for b in bs])
            P = _positions(chain, Q).reshape(len(idx), n + 1, Pn, 3)
            PT = None
            if SigT is not None:
                # the tension derivatives at the same linearisation point, warm from its solution
                X0 = np.repeat(Xr[:, 0], nc, axis=0)
                T0 = np.repeat(T[idx], nc, axis=0) + np.tile(np.eye(nc) * tension_step, (len(idx), 1))
                q0 = Q.reshape(len(idx), n + 1, chain.n_elements, 3)[:, 0]
                bT = model.solve(X0, np.maximum(T0, 0.0), np.repeat(on[idx], nc), np.repeat(q0, nc, axis=0))
                PT = _positions(chain, bT.q).reshape(len(idx), nc, Pn, 3)
                bad = ~bT.converged.reshape(len(idx), nc).all(axis=1)
                PT[bad] = np.nan
                failed[idx[bad]] = True
            nodes[idx], var[idx], tip_cov[idx] = _first_order(
                P, Xr, mean[idx], cov[idx], PT, tension_step, None if SigT is None else SigT[idx]
            )
        if (~have).any():
            rest = np.flatnonzero(~have)
            sub = propagate_shape(
                model,
                mean[rest],
                cov[rest],
                T[rest],
                on[rest],
                "linear",
                None if warm_q is None else np.asarray(warm_q)[rest],
                tension_cov=None if SigT is None else SigT[rest],
                tension_step=tension_step,
            )
            nodes[rest], tip_cov[rest], failed[rest] = sub.nodes, sub.tip_cov, sub.failed
            var[rest] = ((sub.nodes_hi95 - sub.nodes) / Z95) ** 2
        return _bounds(nodes, var, tip_cov, failed, method)
    use_T = SigT is not None
    if method == "unscented":
        na = n + nc if use_T else n
        A = np.zeros((K, na, na))
        A[:, :n, :n] = cov
        if use_T:
            A[:, n:, n:] = SigT
        ya = np.concatenate([mean, T], axis=1) if use_T else mean
        pts = MerweScaledSigmaPoints(na, alpha=alpha, beta=beta, kappa=kappa)
        lam = alpha**2 * (na + kappa) - na
        off = np.swapaxes(_sqrt_psd((na + lam) * A), 1, 2)  # rows: the offsets
        Y = np.concatenate([ya[:, None, :], ya[:, None, :] + off, ya[:, None, :] - off], axis=1)
        S, TS = Y[:, :, :n], (Y[:, :, n:] if use_T else np.repeat(T[:, None, :], Y.shape[1], axis=1))
        Wm, Wc = np.asarray(pts.Wm), np.asarray(pts.Wc)
    elif method == "linear":
        h = np.concatenate([[1e-4] * 3, [1e-3], [1e-4] * nc])
        H = np.where(mean + h > lay.upper(), -h, h)
        H = np.where(mean + H < lay.lower(), np.abs(H), H)  # (K, n)
        S = np.repeat(mean[:, None, :], n + 1 + (nc if use_T else 0), axis=1)
        S[:, 1 : n + 1, :] += H[:, :, None] * np.eye(n)[None]
        TS = np.repeat(T[:, None, :], S.shape[1], axis=1)
        if use_T:
            TS[:, n + 1 :, :] += np.eye(nc)[None] * tension_step
    else:
        raise InputError(f"method = {method!r}; use 'unscented', 'linear' or 'linearization'")
    m = S.shape[1]
    warm = None if warm_q is None else np.repeat(np.asarray(warm_q, float), m, axis=0)
    batch = model.solve(S.reshape(K * m, n), np.maximum(TS.reshape(K * m, nc), 0.0), np.repeat(on, m), warm)
    conv = batch.converged.reshape(K, m)
    P = _positions(chain, batch.q).reshape(K, m, Pn, 3)
    P[~conv] = np.nan
    if method == "unscented":
        nodes0 = P[:, 0]
        pbar = np.einsum("m,kmpc->kpc", Wm, P)
        d = P - pbar[:, None]
        var = np.einsum("m,kmpc->kpc", Wc, d**2)
        dt = d[:, :, -1, :]
        tip_cov = np.einsum("m,kmi,kmj->kij", Wc, dt, dt)
    else:
        nodes0, var, tip_cov = _first_order(
            P[:, : n + 1], S[:, : n + 1], mean, cov, P[:, n + 1 :] if use_T else None, tension_step, SigT
        )
    return _bounds(nodes0, var, tip_cov, ~np.asarray(conv.all(axis=1)), method)
