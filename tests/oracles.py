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
