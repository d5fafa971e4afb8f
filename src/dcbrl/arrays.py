"""The array type aliases of the kernels and the step-by-step API, defined once."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

F = NDArray[np.float64]
I = NDArray[np.int64]
Bool = NDArray[np.bool_]
#: A Q-table Q[..., o, a] in the team's precision (float64 or float32).
Table = NDArray[np.floating]
