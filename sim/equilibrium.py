"""The plant's start: a static distribution of the gravity wrench over the m cables."""

from __future__ import annotations

import numpy as np
from scipy.optimize import lsq_linear


def tension_distribution(at: np.ndarray, wrench: np.ndarray, t_min: np.ndarray,
                         t_max: np.ndarray) -> np.ndarray:
    """Tensions u with ``Aᵀ u = w`` inside [t_min, t_max], near the minimum-norm solution.

    Bounded least squares (scipy's lsq_linear) on ``[Aᵀ; ε I] u ≈ [w; 0]``, then the small
    residual is removed along the pseudo-inverse. Raises ValueError when the wrench cannot be
    produced within the limits.
    """
    eps = 1e-4
    n = at.shape[1]
    a = np.vstack([at, eps * np.eye(n)])
    b = np.concatenate([wrench, np.zeros(n)])
    sol = lsq_linear(a, b, bounds=(t_min, t_max), method="bvls", tol=1e-12)
    u = sol.x + np.linalg.pinv(at) @ (wrench - at @ sol.x)
    scale = max(1.0, float(np.linalg.norm(wrench)))
    if (np.linalg.norm(at @ u - wrench) > 1e-6 * scale or np.any(u < t_min - 1e-6)
            or np.any(u > t_max + 1e-6)):
        raise ValueError(f"the wrench {np.round(wrench, 4).tolist()} cannot be held with "
                         f"tensions within [{t_min.min():g}, {t_max.max():g}] N")
    return np.clip(u, t_min, t_max)
