"""Oracles shared by several test modules, written from the literature, not from the package."""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm


def singer_van_loan(alpha: float, sigma2: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """One axis of the Singer model, ``(Phi, Q)`` ``(3, 3)``, by Van Loan's (1978) method.

    The continuous model is ``ẋ = A x + w`` with ``A = [[0, 1, 0], [0, 0, 1], [0, 0, -α]]`` and
    white noise of spectral density ``2 α σ²`` on the acceleration; ``expm([[-A, W], [0, Aᵀ]] dt)``
    is ``[[., Φ⁻¹ Q], [0, Φᵀ]]``.
    """
    A = np.array([[0, 1, 0], [0, 0, 1], [0, 0, -alpha]], dtype=float)
    W = np.zeros((3, 3))
    W[2, 2] = 2 * alpha * sigma2
    M = np.zeros((6, 6))
    M[:3, :3], M[:3, 3:], M[3:, 3:] = -A * dt, W * dt, A.T * dt
    E = expm(M)
    Phi = E[3:, 3:].T
    return Phi, Phi @ E[:3, 3:]


#: UAV-target offsets [m] a planning pair is checked at: far, near, and inside a 100 m clamp
PLAN_OFFSETS = [(3.0e4, -4.0e4), (-7.0e4, 2.0e3), (150.0, 20.0), (60.0, -30.0), (5.0, 1.0)]


def check_planning_pair(plan, vjp, information, params, s0: float, a: float, c: float) -> None:
    """A sensor entry's RHO planning pair against its own information and central differences.

    ``plan(d0, d1, s, se, a, c, params)`` gives the entries (J00, J01, J11) of one planned scan from
    the UAV-target offset ``d`` (``s = |d|^2``, ``se = max(s, s0)`` the clamped one);
    ``vjp(d0, d1, s, se, s0, a, c, jb00, jb01, jb11, params)`` the derivative of
    ``jb00 J00 + 2 jb01 J01 + jb11 J11`` with respect to ``d``. Outside the clamp ``plan`` must equal
    ``information(r, theta)`` (the 2x2 position information); the derivative is checked on both
    sides of the clamp, and both stay finite over the target.
    """
    jb = (0.7, -0.3, 1.9)
    for d0, d1 in PLAN_OFFSETS:
        s = d0 * d0 + d1 * d1
        if s > s0:
            ref = information(np.sqrt(s), np.arctan2(d1, d0))
            np.testing.assert_allclose(plan(d0, d1, s, s, a, c, params), [ref[0, 0], ref[0, 1], ref[1, 1]], rtol=1e-12)

        def weighted(x, y):
            s = x * x + y * y
            j00, j01, j11 = plan(x, y, s, max(s, s0), a, c, params)
            return jb[0] * j00 + 2 * jb[1] * j01 + jb[2] * j11

        got = vjp(d0, d1, s, max(s, s0), s0, a, c, *jb, params)
        h = 1e-4 * max(abs(d0), abs(d1))
        num = [(weighted(d0 + h, d1) - weighted(d0 - h, d1)) / (2 * h)]
        num.append((weighted(d0, d1 + h) - weighted(d0, d1 - h)) / (2 * h))
        np.testing.assert_allclose(got, num, rtol=1e-6, atol=1e-9 * max(abs(g) for g in num))
    assert np.isfinite(plan(0.0, 0.0, 0.0, s0, a, c, params)).all()  # over the target: finite
    assert np.isfinite(vjp(0.0, 0.0, 0.0, s0, s0, a, c, *jb, params)).all()
