"""Imports deferred to first use, for a fast start-up (issue 15, docs/performance.md).

``scipy.stats`` alone takes 0.7-0.9 s to import here, ``scipy.ndimage`` 0.35 s, most of a
1-pass render; the render needs them only from its second pass on (the bound needs two samples)
or for an error target. :func:`module` returns a stand-in that imports the module at its first
attribute access, so ``stats = lazy.module("scipy.stats")`` at the top of a module keeps every
``stats.t.ppf(...)`` below it as it was.

:func:`t_quantile` is Student's t quantile as ``scipy.stats.t.ppf`` computes it
(``scipy.special.stdtrit``, which ``t.ppf`` calls: the same double, see
``tests/test_estimate.py::test_t_quantile_is_scipy_stats``) from ``scipy.special`` alone, whose
import costs a third of ``scipy.stats``'.
"""
from __future__ import annotations

import importlib
import types


class _LazyModule(types.ModuleType):
    """A module object whose attributes come from ``name``, imported at the first access."""

    def __init__(self, name: str):
        super().__init__(name)
        self.__dict__["_lazy_target"] = None

    def _load(self):
        mod = self.__dict__["_lazy_target"]
        if mod is None:
            mod = importlib.import_module(self.__name__)
            self.__dict__["_lazy_target"] = mod
        return mod

    def __getattr__(self, attr: str):
        return getattr(self._load(), attr)

    def __dir__(self):
        return dir(self._load())


def module(name: str) -> types.ModuleType:
    """``name`` imported at the first attribute access (at once if it is imported already)."""
    import sys
    return sys.modules[name] if name in sys.modules else _LazyModule(name)


def t_quantile(q, df):
    """Student's t quantile ``scipy.stats.t.ppf(q, df)`` for 0 < q < 1 and df > 0, bit for bit
    (``t.ppf`` is ``scipy.special.stdtrit(df, q) * 1.0 + 0.0`` there), importing only
    ``scipy.special``. A float for scalar arguments, an array otherwise."""
    from scipy import special
    out = special.stdtrit(df, q)
    return float(out) if getattr(out, "ndim", 0) == 0 else out


def norm_pdf(x):
    """``scipy.stats.norm.pdf(x)`` bit for bit (its ``_norm_pdf``: ``exp(-x^2/2) / sqrt(2 pi)``;
    0 at +-inf, NaN at NaN), without importing scipy at all."""
    import numpy as np
    x = np.asarray(x, np.float64)
    return np.exp(-x**2 / 2.0) / np.sqrt(2 * np.pi)


def norm_cdf(x):
    """``scipy.stats.norm.cdf(x)`` bit for bit (``scipy.special.ndtr``)."""
    import numpy as np
    from scipy import special
    return special.ndtr(np.asarray(x, np.float64))


def norm_ppf(q):
    """``scipy.stats.norm.ppf(q)`` for 0 < q < 1 bit for bit (``scipy.special.ndtri``); a float
    for a scalar ``q``."""
    from scipy import special
    out = special.ndtri(q)
    return float(out) if getattr(out, "ndim", 0) == 0 else out
