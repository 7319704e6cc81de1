"""Shared noise table (Salimans et al. 2017): workers get indices, never noise vectors.

One float32 block of i.i.d. N(0, 1) samples, generated from a seed, so every process that
holds the table (or a zero-copy view of it from Ray's object store) reads the same ε for the
same index. A perturbation of a ``dim``-parameter policy is ``table[index : index + dim]``.
"""

from __future__ import annotations

import numpy as np

DEFAULT_SIZE = 25_000_000  # 100 MB of float32; the ES-starter used 250M (1 GB)


def noise_seed(run_seed: int) -> list[int]:
    """The seed of a run's noise table: its own stream of the run seed (as the service uses)."""
    return [int(run_seed), 0xB6E5]


def make_noise(size: int = DEFAULT_SIZE, seed=123) -> np.ndarray:
    """The noise block, shape ``(size,)``, float32, N(0, 1), deterministic in ``seed`` (an int
    or a sequence of ints, as ``numpy.random.default_rng`` takes)."""
    if size < 1:
        raise ValueError(f"noise table size must be >= 1, got {size}")
    rng = np.random.default_rng(seed)
    return rng.standard_normal(size, dtype=np.float32)


class NoiseTable:
    """Index-addressed view over a float32 noise block.

    ``noise`` may be a read-only array from the object store; the table never writes to it.
    """

    def __init__(self, noise: np.ndarray, dim: int):
        if noise.ndim != 1 or noise.dtype != np.float32:
            raise ValueError("noise must be a 1-d float32 array")
        if not 1 <= dim <= noise.size:
            raise ValueError(f"parameter dimension {dim} does not fit a table of {noise.size}")
        self.noise = noise
        self.dim = int(dim)

    @classmethod
    def from_seed(cls, dim: int, size: int = DEFAULT_SIZE, seed: int = 0) -> NoiseTable:
        """The table of a run with seed ``seed`` (the service's, see :func:`noise_seed`)."""
        return cls(make_noise(size, noise_seed(seed)), dim)

    @property
    def size(self) -> int:
        return int(self.noise.size)

    def slice(self, index: int) -> np.ndarray:
        """ε for one perturbation: a read-only view of shape ``(dim,)``."""
        return self.noise[index : index + self.dim]

    def rows(self, indices: np.ndarray) -> np.ndarray:
        """Stack the ε of several indices: shape ``(len(indices), dim)``, float32 (a copy)."""
        indices = np.asarray(indices, dtype=np.int64)
        return self.noise[indices[:, None] + np.arange(self.dim)[None, :]]

    def sample_indices(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """``count`` start indices drawn uniformly so every slice fits; shape ``(count,)``."""
        return rng.integers(0, self.size - self.dim + 1, size=count, dtype=np.int64)
