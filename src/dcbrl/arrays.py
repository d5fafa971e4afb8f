"""The array type aliases of the kernels and the step-by-step API, defined once."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

F = NDArray[np.float64]
I = NDArray[np.int64]
Bool = NDArray[np.bool_]
#: Vector observations (keys) [N, D] float32: the o^p that similarity RETRIEVE compares (SPEC 6.5).
F32 = NDArray[np.float32]
#: A Q-table Q[..., o, a] in the team's precision (float64 or float32).
Table = NDArray[np.floating]
