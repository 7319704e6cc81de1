"""Running observation statistics (mean and std), merged exactly from workers' partial sums.

Both families normalise observations with them: ES policies (:mod:`bges.es.policies`) and
the policy-gradient learners (:mod:`bges.pg`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

STD_FLOOR = 1e-2  # as in Salimans et al.: never divide by a near-zero std


@dataclass
class RunningStat:
    """Mean and variance of a stream of vectors, mergeable exactly (Chan et al. 1979).

    Holds ``count``, ``mean`` (shape ``(d,)``) and ``m2`` (sum of squared deviations,
    shape ``(d,)``). Merging the partial statistics of several workers gives the statistics
    of the concatenated data, up to floating-point rounding.
    """

    count: float
    mean: np.ndarray
    m2: np.ndarray

    @classmethod
    def zeros(cls, dim: int) -> RunningStat:
        return cls(0.0, np.zeros(dim), np.zeros(dim))

    @classmethod
    def from_batch(cls, x: np.ndarray) -> RunningStat:
        """Statistics of a batch ``x`` of shape ``(n, d)``."""
        x = np.asarray(x, dtype=np.float64)
        if x.shape[0] == 0:
            return cls.zeros(x.shape[1])
        mean = x.mean(axis=0)
        return cls(float(x.shape[0]), mean, ((x - mean) ** 2).sum(axis=0))

    def merge(self, other: RunningStat) -> RunningStat:
        """Statistics of the union of both streams (parallel variance formula)."""
        n = self.count + other.count
        if other.count == 0:
            return RunningStat(self.count, self.mean.copy(), self.m2.copy())
        if self.count == 0:
            return RunningStat(other.count, other.mean.copy(), other.m2.copy())
        delta = other.mean - self.mean
        mean = self.mean + delta * (other.count / n)
        m2 = self.m2 + other.m2 + delta**2 * (self.count * other.count / n)
        return RunningStat(n, mean, m2)

    @property
    def var(self) -> np.ndarray:
        return self.m2 / self.count if self.count > 1 else np.ones_like(self.mean)

    @property
    def std(self) -> np.ndarray:
        """Standard deviation floored at ``STD_FLOOR``; ones before any data."""
        return np.maximum(np.sqrt(self.var), STD_FLOOR)

    def normalization(self, enabled: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """(mean, std) to normalise observations with; the identity if disabled or no data."""
        if enabled and self.count > 1:
            return self.mean.copy(), self.std
        return np.zeros_like(self.mean), np.ones_like(self.mean)

    def to_array(self) -> np.ndarray:
        """Pack as ``(2d + 1,)`` float64: [count, mean..., m2...] for cheap transport."""
        return np.concatenate([[self.count], self.mean, self.m2])

    @classmethod
    def from_array(cls, packed: np.ndarray) -> RunningStat:
        d = (packed.shape[0] - 1) // 2
        return cls(float(packed[0]), packed[1 : 1 + d].copy(), packed[1 + d :].copy())
