"""Input geometry shared by the behavioural regularisers: validation, costs, standardisation.

Point sets are ``(num_points, dim)`` float arrays of behavioural embeddings Φ(τ). Costs
C(x, y) between them are computed on inputs centred by their pooled mean, so large offsets
(reward-to-go vectors in the hundreds) cost no precision. :class:`Frame` is where the WD test
functions' random features are evaluated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "COSTS",
    "FRAME_SHIFT",
    "FRAME_STRETCH",
    "Frame",
    "check_cost",
    "cost_matrix",
    "pooled_standardization",
    "squared_distances",
    "validate_point_sets",
    "validate_points",
]

COSTS = ("sqeuclidean", "l1", "l2")
# cost(x, y) = s**k · cost((x − c)/s, (y − c)/s): degree of homogeneity of each cost.
COST_DEGREE = {"sqeuclidean": 2, "l1": 1, "l2": 1}
FRAME_SHIFT = 0.5  # a frame is kept while the data's centre moves less than this many radii
FRAME_STRETCH = 1.5  # ... and its RMS radius changes by less than this factor
_CHUNK_ELEMENTS = 1 << 22  # bound on temporaries of chunked computations (elements)


def validate_points(a: ArrayLike, name: str, convert: bool = True) -> np.ndarray:
    """(num_points, dim) float64 copy of ``a``; ValueError naming ``name`` if it is not one.

    Rejects arrays that are not 2-D, empty ones and NaN/inf entries. ``convert = False``
    keeps a float32 or float64 array as it is (checked, not copied).
    """
    arr = np.asarray(a)
    if convert or arr.dtype not in (np.float32, np.float64):
        arr = np.asarray(arr, dtype=np.float64)
    if arr.ndim != 2:
        raise ValueError(f"{name} must be a 2-D array (num_points, dim), got shape {arr.shape}")
    if arr.shape[0] < 1 or arr.shape[1] < 1:
        raise ValueError(f"{name} must hold at least one point of dimension >= 1, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or infinite values")
    return arr


def validate_point_sets(
    x: ArrayLike, y: ArrayLike, convert: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Validate two point sets (n, d) and (m, d) of the same dimension; float64 arrays
    (``convert = False``: float32 ones kept, see :func:`validate_points`)."""
    x = validate_points(x, "x", convert)
    y = validate_points(y, "y", convert)
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"x and y must have the same dimension, got x {x.shape} and y {y.shape}")
    return x, y


def check_cost(cost: str) -> str:
    if cost not in COSTS:
        raise ValueError(f"unknown cost {cost!r}; expected one of {COSTS}")
    return cost


def pooled_standardization(x: ArrayLike, y: ArrayLike) -> tuple[np.ndarray, float]:
    """Pooled centre and scalar scale of two point sets.

    Args:
        x: (n, d) points.
        y: (m, d) points.

    Returns:
        ``(center, scale)``: center (d,) is the mean of the n + m pooled points; scale is the
        pooled RMS distance to it, ``sqrt(mean_i ‖z_i − center‖²)``, floored at
        ``1e-12 · max|center|`` (and the smallest normal float) so that identical sets or a
        single point give a finite, positive scale.
    """
    x, y = validate_point_sets(x, y)
    n, m = x.shape[0], y.shape[0]
    center = (x.sum(0) + y.sum(0)) / (n + m)
    sq = np.einsum("ij,ij->", x - center, x - center) + np.einsum("ij,ij->", y - center, y - center)
    scale = math.sqrt(sq / (n + m))
    floor = max(1e-12 * float(np.abs(center).max()), np.finfo(np.float64).tiny)
    return center, max(scale, floor)


def squared_distances(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(n, m) squared Euclidean distances via ‖u‖² + ‖v‖² − 2 u vᵀ, clipped at 0."""
    sq = np.einsum("ij,ij->i", u, u)[:, None] + np.einsum("ij,ij->i", v, v)[None, :]
    sq -= 2.0 * (u @ v.T)
    np.maximum(sq, 0.0, out=sq)
    return sq


def raw_cost(u: np.ndarray, v: np.ndarray, cost: str) -> np.ndarray:
    """(n, m) cost matrix of already-validated (and ideally centred) points."""
    if cost == "sqeuclidean":
        return squared_distances(u, v)
    if cost == "l2":
        return np.sqrt(squared_distances(u, v))
    out = np.empty((u.shape[0], v.shape[0]))
    rows = max(1, _CHUNK_ELEMENTS // max(1, v.shape[0] * u.shape[1]))
    for start in range(0, u.shape[0], rows):  # chunks bound the (rows, m, d) temporary
        blk = u[start : start + rows]
        out[start : start + rows] = np.abs(blk[:, None, :] - v[None, :, :]).sum(-1)
    return out


def cost_matrix(x: ArrayLike, y: ArrayLike, cost: str = "sqeuclidean") -> np.ndarray:
    """Ground cost between two point sets, vectorised.

    Args:
        x: (n, d) points.
        y: (m, d) points.
        cost: ``"sqeuclidean"`` ‖x − y‖² (default; via ‖x‖² + ‖y‖² − 2 x yᵀ on inputs centred
            by their pooled mean, clipped at 0), ``"l2"`` ‖x − y‖, or ``"l1"`` ‖x − y‖₁.

    Returns:
        (n, m) float64 matrix C_ij = C(x_i, y_j) in the inputs' units.
    """
    x, y = validate_point_sets(x, y)
    check_cost(cost)
    center = (x.sum(0) + y.sum(0)) / (x.shape[0] + y.shape[0])
    return raw_cost(x - center, y - center, cost)


@dataclass(frozen=True)
class Frame:
    """Where the test functions' random features are evaluated: u = (x − center) / input_scale.

    ``center`` (d,) and ``scale`` are the pooled mean and RMS radius of the points the frame
    was fitted on; ``input_scale = scale · bandwidth · N^(−1/(d+4))`` (Scott's factor, N the
    number of pooled points). λ = pᵀφ(u) is a fixed function of the embedding for as long as
    the frame is kept, which is what lets Algorithm 1 warm-start across iterations.
    """

    center: np.ndarray
    scale: float
    input_scale: float

    @classmethod
    def fit(cls, center: np.ndarray, scale: float, num_points: int, bandwidth: float) -> Frame:
        dim = center.shape[0]
        return cls(center, scale, scale * bandwidth * num_points ** (-1.0 / (dim + 4)))

    def holds(self, center: np.ndarray, scale: float) -> bool:
        """Whether data with pooled mean ``center`` and RMS radius ``scale`` stays in the frame.

        True while the data's centre lies within ``FRAME_SHIFT`` radii of the frame's and its
        radius within a factor ``FRAME_STRETCH`` of it, so the kernel width stays matched to
        the data.
        """
        shift = float(np.linalg.norm(center - self.center))
        ratio = scale / self.scale
        return shift <= FRAME_SHIFT * self.scale and 1 / FRAME_STRETCH <= ratio <= FRAME_STRETCH

    def feature_inputs(self, x: np.ndarray) -> np.ndarray:
        """Inputs of the unit-bandwidth feature map, (n, d)."""
        return (x - self.center) / self.input_scale
