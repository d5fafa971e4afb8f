"""The vector form of o^p an environment gives (SPEC 6.5): its features' bounds, and for
discrete features their counts. An environment's observation space, so it lives with the
environments; DCBRL's similarity retrieval (`dcbrl.learners`) reads it."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class KeySpace:
    """The vector form of o^p a world gives (SPEC 6.5), read by DCBRL's similarity retrieval: D
    features with bounds low, high [D]; discrete features (the grid's, a ``MultiDiscrete``)
    also have nvec [D], the count of integer values from low, whose mixed-radix code (feature 0
    least significant, `envs.features.FeatureLayout.index`) is the table row o^p."""

    low: NDArray[np.float64]
    high: NDArray[np.float64]
    nvec: NDArray[np.int64] | None = None

    @classmethod
    def of_space(cls, space: Any) -> KeySpace:
        """From a Gymnasium ``MultiDiscrete`` (discrete features) or ``Box`` (continuous)."""
        from gymnasium.spaces import Box, MultiDiscrete

        if isinstance(space, MultiDiscrete):
            nvec = np.asarray(space.nvec, np.int64).reshape(-1)
            start = np.asarray(getattr(space, "start", np.zeros_like(nvec)), np.int64).reshape(-1)
            return cls(start.astype(np.float64), (start + nvec - 1).astype(np.float64), nvec)
        if isinstance(space, Box):
            return cls(np.asarray(space.low, np.float64).reshape(-1),
                       np.asarray(space.high, np.float64).reshape(-1))
        raise ValueError(f"vector observations must be a MultiDiscrete or a Box, got {space}")

    @property
    def n_features(self) -> int:
        return int(self.low.shape[0])

    @property
    def discrete(self) -> bool:
        return self.nvec is not None

    @property
    def size(self) -> int:
        """Distinct discrete vectors (the exact codes' range); 0 for continuous ones."""
        return 0 if self.nvec is None else int(np.prod(self.nvec))
