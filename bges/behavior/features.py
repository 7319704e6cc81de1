"""Random Fourier features for the RBF kernel (Rahimi & Recht, 2007).

The behavioural test functions of BGES are linear in a random feature map,
``λ(x) = pᵀ φ(x)`` (paper, Sec. 3.2 and Eq. 5), where φ approximates the RBF kernel

    k(x, y) = exp(-‖x − y‖² / (2 s²)) ≈ φ(x)ᵀ φ(y),
    φ(x) = sqrt(2 / D) · cos(xᵀ W + b),   W ~ N(0, s⁻² I) of shape (d, D),  b ~ U[0, 2π)^D.

The map is a pure function of ``(seed, input_dim, num_features, bandwidth)``, so the BGES
master only has to remember those four numbers to rebuild it (e.g. after a checkpoint
restore) instead of shipping the (d, D) matrix around.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, DTypeLike

__all__ = ["RandomFeatures"]


class RandomFeatures:
    """Random Fourier feature map for the RBF kernel ``exp(-‖x − y‖² / (2 bandwidth²))``.

    Args:
        input_dim: d, dimension of the inputs.
        num_features: D, number of random features (the paper uses D = 1000, App. B.2).
        bandwidth: s > 0, RBF length scale in the units of the inputs.
        seed: seed of the generator that draws ``W`` and ``b``; together with the three
            arguments above it determines the map exactly.

    Attributes:
        W: (d, D) float64 random frequencies, entries N(0, 1 / bandwidth²).
        b: (D,) float64 random phases, U[0, 2π).
    """

    def __init__(
        self, input_dim: int, num_features: int = 1000, bandwidth: float = 1.0, seed: int = 0
    ) -> None:
        if int(input_dim) != input_dim or input_dim < 1:
            raise ValueError(f"input_dim must be a positive integer, got {input_dim!r}")
        if int(num_features) != num_features or num_features < 1:
            raise ValueError(f"num_features must be a positive integer, got {num_features!r}")
        if not (np.isfinite(bandwidth) and bandwidth > 0):
            raise ValueError(f"bandwidth must be a finite positive number, got {bandwidth!r}")
        self.input_dim = int(input_dim)
        self.num_features = int(num_features)
        self.bandwidth = float(bandwidth)
        self.seed = int(seed)
        rng = np.random.default_rng([self.seed, self.input_dim, self.num_features])
        self.W = rng.standard_normal((self.input_dim, self.num_features)) / self.bandwidth
        self.b = rng.uniform(0.0, 2.0 * np.pi, size=self.num_features)
        self._scale = np.sqrt(2.0 / self.num_features)
        self._W32: np.ndarray | None = None
        self._b32: np.ndarray | None = None

    def __call__(self, x: ArrayLike, dtype: DTypeLike = np.float64) -> np.ndarray:
        """Features of a batch of points.

        Args:
            x: (n, d) inputs (a single point of shape (d,) is treated as (1, d)).
            dtype: float64 (default) or float32; float32 halves the cost of the (n, d) @ (d, D)
                product and is accurate to ~1e-6 relative, ample for Algorithm 1.

        Returns:
            (n, D) array ``sqrt(2/D) · cos(x W + b)`` of the requested dtype.
        """
        x = np.asarray(x)
        if x.ndim == 1:
            x = x[None, :]
        if x.ndim != 2 or x.shape[1] != self.input_dim:
            raise ValueError(f"x must have shape (n, {self.input_dim}), got {np.shape(x)}")
        if np.dtype(dtype) == np.float32:
            if self._W32 is None:
                self._W32 = self.W.astype(np.float32)
                self._b32 = self.b.astype(np.float32)
            proj = x.astype(np.float32, copy=False) @ self._W32
            proj += self._b32
            np.cos(proj, out=proj)
            proj *= np.float32(self._scale)
            return proj
        if np.dtype(dtype) != np.float64:
            raise ValueError(f"dtype must be float32 or float64, got {np.dtype(dtype)}")
        proj = x.astype(np.float64, copy=False) @ self.W
        proj += self.b
        np.cos(proj, out=proj)
        proj *= self._scale
        return proj

    def kernel(self, x: ArrayLike, y: ArrayLike) -> np.ndarray:
        """Exact RBF kernel matrix (n, m) that the features approximate (for checks)."""
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        y = np.atleast_2d(np.asarray(y, dtype=np.float64))
        sq = (x * x).sum(1)[:, None] + (y * y).sum(1)[None, :] - 2.0 * (x @ y.T)
        return np.exp(-np.maximum(sq, 0.0) / (2.0 * self.bandwidth**2))
