"""Object placement nearer the centre of each task's ranges (the multi-view protocol's
"stable objects", paper Table 12) without touching the tasks' own reset code.

Every task draws its placements with ``rng.uniform(lo, hi)``; :class:`CentredRng` shrinks each
such draw towards the middle of its range by ``spread`` (1 = the full range). Discrete draws
(colours, slots, orderings) are left as they are, so episodes still differ in those.
"""

from __future__ import annotations

import numpy as np


class CentredRng:
    """A ``numpy.random.Generator`` whose ``uniform`` draws cover only the central ``spread``
    of each requested range; every other method is the wrapped generator's."""

    def __init__(self, rng: np.random.Generator, spread: float):
        if not 0.0 < spread <= 1.0:
            raise ValueError(f"spread must be in (0, 1], got {spread}")
        self._rng = rng
        self.spread = float(spread)

    def uniform(self, low=0.0, high=1.0, size=None):
        mid = (np.asarray(low, dtype=np.float64) + np.asarray(high, dtype=np.float64)) / 2.0
        u = self._rng.uniform(low, high, size)
        out = mid + self.spread * (u - mid)
        return float(out) if np.ndim(out) == 0 and size is None else out

    def __getattr__(self, name):
        return getattr(self._rng, name)
