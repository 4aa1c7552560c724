"""Float64 Fresnel reflectance for the integrator tests' analytic expectations."""

from __future__ import annotations

import numpy as np


def fresnel_from_outside(cos_i, eta: float) -> np.ndarray:
    """Unpolarized Fresnel reflectance of a dielectric of relative IOR eta seen from outside."""
    cos_i = np.asarray(cos_i, np.float64)
    cos_t = np.sqrt(1.0 - (1.0 - cos_i**2) / eta**2)
    rs = (cos_i - eta * cos_t) / (cos_i + eta * cos_t)
    rp = (eta * cos_i - cos_t) / (eta * cos_i + cos_t)
    return 0.5 * (rs**2 + rp**2)
