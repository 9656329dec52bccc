"""Row-wise 3-vector cross products for the simulator's per-step maths.

np.cross moves axes around before multiplying, which dominates its cost on the few to few hundred rows
the simulated sensors and the slip ground truth pass it; this is the same products and differences
(bit for bit) without that.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def cross_rows(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """a × b row by row for (n, 3) arrays (either may be a single 3-vector, broadcast to every row)."""
    a, b = np.broadcast_arrays(np.asarray(a, dtype=float), np.asarray(b, dtype=float))
    a, b = np.atleast_2d(a), np.atleast_2d(b)
    out = np.empty(a.shape)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out
