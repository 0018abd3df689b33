"""The smoothing kernels: the one definition used by the OpenCL gather and by the host.

Each kernel is a radially symmetric polynomial k(t) = sum_n a_n t^n on the unit disc (t <= 1),
normalised to K = k / (2 pi sum_n a_n / (n + 2)) so that its 2D integral is 1. For such a
polynomial the 2D Laplacian in t is K'' + K'/t = sum_n n^2 a_n t^(n-2); it is usable for the
Laplacian of radiance only when the kernel is C^1 at the rim (K(1) = K'(1) = 0), otherwise the
pointwise formula misses a delta ring on t = 1 (box, Epanechnikov).

Constants (2D, unit radius): k2 = int t_1^2 K d^2t = pi sum_n a_n / (n + 4) / norm, per axis, so
that the bias of a kernel estimate at radius R is B ~ 1/2 R^2 k2 Laplacian(L) (Silverman 1986).
The coefficients go to the device as build-time defines (:func:`defines`).
"""
from __future__ import annotations

from dataclasses import dataclass
from math import pi

import numpy as np

N_COEFFS = 7


@dataclass(frozen=True)
class Kernel:
    name: str
    poly: tuple[float, ...]   # unnormalised a_0 .. a_6

    @property
    def integral(self) -> float:
        """2D integral of the unnormalised polynomial over the unit disc."""
        return 2.0 * pi * sum(a / (n + 2) for n, a in enumerate(self.poly))

    @property
    def coeffs(self) -> np.ndarray:
        """Normalised coefficients of K."""
        c = np.zeros(N_COEFFS)
        c[: len(self.poly)] = self.poly
        return c / self.integral

    @property
    def k2(self) -> float:
        return pi * sum(a / (n + 4) for n, a in enumerate(self.poly)) / self.integral

    @property
    def smooth(self) -> bool:
        """C^1 at the rim: usable for the Laplacian."""
        c = self.coeffs
        n = np.arange(N_COEFFS)
        return abs(c.sum()) < 1e-12 * abs(c[0]) + 1e-15 and abs((n * c).sum()) < 1e-12 * abs(c[0]) + 1e-15

    def value(self, t):
        t = np.asarray(t, float)
        return np.where(t <= 1.0, np.polynomial.polynomial.polyval(t, self.coeffs), 0.0)

    def derivative(self, t):
        t = np.asarray(t, float)
        d = np.polynomial.polynomial.polyder(self.coeffs)
        return np.where(t <= 1.0, np.polynomial.polynomial.polyval(t, d), 0.0)

    def laplacian(self, t):
        """K'' + K'/t inside the disc (2D radial Laplacian in units of 1/radius^2)."""
        t = np.asarray(t, float)
        c = self.coeffs
        if c[1] != 0.0:
            raise ValueError(f"kernel {self.name!r} has a linear term: its Laplacian is singular at 0")
        lap = np.array([n * n * c[n] for n in range(2, N_COEFFS)])
        return np.where(t <= 1.0, np.polynomial.polynomial.polyval(t, lap), 0.0)


KERNELS: dict[str, Kernel] = {
    "box": Kernel("box", (1.0,)),
    "epanechnikov": Kernel("epanechnikov", (1.0, 0.0, -1.0)),
    "biweight": Kernel("biweight", (1.0, 0.0, -2.0, 0.0, 1.0)),
    "triweight": Kernel("triweight", (1.0, 0.0, -3.0, 0.0, 3.0, 0.0, -1.0)),
    "smoothstep": Kernel("smoothstep", (1.0, 0.0, 0.0, -10.0, 15.0, -6.0)),
}


def get_kernel(name: str, *, for_laplacian: bool = False) -> Kernel:
    try:
        k = KERNELS[name]
    except KeyError:
        raise ValueError(f"kernel {name!r}: unknown; choose one of {sorted(KERNELS)}") from None
    if for_laplacian and not k.smooth:
        smooth = sorted(n for n, v in KERNELS.items() if v.smooth)
        raise ValueError(f"kernel {name!r} is not C^1 at the rim, so its Laplacian misses a delta ring "
                         f"on t = 1; use one of {smooth} for the Laplacian")
    return k


def defines(radiance: Kernel, laplacian: Kernel) -> dict[str, str]:
    """Build-time defines for cl/smoothing.h."""
    out = {}
    for prefix, k in (("KA", radiance), ("LA", laplacian)):
        for n, c in enumerate(k.coeffs):
            out[f"{prefix}{n}"] = f"{c:.9e}f"
    return out
