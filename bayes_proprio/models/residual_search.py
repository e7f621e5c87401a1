"""One step of the 1-D least-squares search over the contact location (Algorithm 1's refinement).

The cost of :class:`~bayes_proprio.models.baseline.Algorithm1` is a sum of squared residuals,
``J(s) = |r(s)|^2`` with ``r`` (m,) the weighted cable-length (and contact-moment) mismatch.  Each
residual component is a smooth function of ``s_c`` between element boundaries, so near the
minimum three solved points ``s_0 < s_1 < s_2`` determine a quadratic model of the whole vector,

.. math::  \\hat r(s) = a + b\\,t + c\\,t^2, \\qquad t = s - s_1,

(componentwise Lagrange interpolation), and the model cost ``|\\hat r|^2`` is a quartic in ``t``.
Its minimum on the search bracket is where the cubic

.. math::  \\tfrac12 \\hat J'(t) = 2\\,c\\!\\cdot\\!c\\, t^3 + 3\\,b\\!\\cdot\\!c\\, t^2
           + (b\\!\\cdot\\!b + 2\\,a\\!\\cdot\\!c)\\, t + a\\!\\cdot\\!b

vanishes, or at a bracket end.  Interpolating the residual vector rather than the cost is what
makes the step accurate: where the residuals are close to linear in ``s_c`` (a Gauss-Newton
problem) the model is exact to second order in the spread of the points, so in a stream, where
the previous estimate lies within the noise of the new one, one or two steps reach the
minimiser to well below a micrometre.

Reference: J. Nocedal and S. J. Wright, Numerical Optimization, 2nd ed., Springer 2006,
Sections 3.5 (interpolation in line searches) and 10.3 (Gauss-Newton).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..errors import InputError

__all__ = ["quadratic_residual_minimum"]


def quadratic_residual_minimum(s: Sequence[float], R: np.ndarray, lo: float, hi: float) -> tuple[float, float]:
    """The minimiser of the quadratic residual model through three points, on ``[lo, hi]``.

    The stationary point is found by Newton's method on ``J'`` from the Gauss-Newton step
    ``t = -a.b / b.b`` (clipped to the bracket); the result is the best of it and the two
    bracket ends under the model cost.

    Parameters
    ----------
    s : sequence of 3 floats
        Distinct contact locations [mm], any order.
    R : ndarray (3, m)
        Residual vectors at ``s`` (dimensionless, weighted); finite.
    lo, hi : float
        The bracket [mm] the minimiser is sought in (``lo <= hi``).

    Returns
    -------
    s_min : float
        The model's minimiser [mm] in ``[lo, hi]``.
    J_min : float
        The model cost there (dimensionless), a prediction of the true cost.
    """
    x0, x1, x2 = float(s[0]), float(s[1]), float(s[2])
    # r(t) = a + b t + c t^2 about x1 (t = s - x1): the Lagrange weights of each coefficient
    h0, h2 = x0 - x1, x2 - x1
    if h0 == 0.0 or h2 == 0.0 or h0 == h2:
        raise InputError(f"the residual model needs three distinct locations s [mm], got {[x0, x1, x2]}")
    q0, q2 = 1.0 / (h0 * (h0 - h2)), 1.0 / (h2 * (h2 - h0))
    W = np.array([[0.0, 1.0, 0.0], [-h2 * q0, -1.0 / h0 - 1.0 / h2, -h0 * q2], [q0, -q0 - q2, q2]])
    abc = W @ R
    G = abc @ abc.T  # Gram matrix of a, b, c
    gram: list[list[float]] = G.tolist()
    (aa, ab, ac), (_, bb, bc), (_, _, cc) = gram
    # J(t) = aa + 2 ab t + (bb + 2 ac) t^2 + 2 bc t^3 + cc t^4
    k1, k2, k3, k4 = 2.0 * ab, bb + 2.0 * ac, 2.0 * bc, cc
    tlo, thi = lo - x1, hi - x1

    def J(t: float) -> float:
        return aa + t * (k1 + t * (k2 + t * (k3 + t * k4)))

    t = -ab / bb if bb > 0.0 else 0.0
    t = min(max(t, tlo), thi)
    for _ in range(30):
        g = k1 + t * (2.0 * k2 + t * (3.0 * k3 + t * 4.0 * k4))
        H = 2.0 * k2 + t * (6.0 * k3 + t * 12.0 * k4)
        if H <= 0.0:
            break
        t_new = min(max(t - g / H, tlo), thi)
        if abs(t_new - t) <= 1e-12 * max(1.0, abs(x1)):
            t = t_new
            break
        t = t_new
    best = min((J(tlo), tlo), (J(thi), thi), (J(t), t))
    return x1 + best[1], best[0]
