"""Deterministic policies over one flat parameter vector, and observation normalisation.

A policy object knows the shapes; the parameters live outside it in a flat float64 vector
θ of shape ``(num_params,)`` so ES can perturb them as θ + σε. Observations are normalised
with the master's running statistics (frozen for an iteration) before the policy sees
them; actions are clipped to the action space's bounds.
"""

from __future__ import annotations

from collections.abc import Sequence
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


class LinearPolicy:
    """a = clip(W · normalise(s) [+ b]), W of shape ``(act_dim, obs_dim)``.

    No bias by default (as in ARS); with ``bias=True`` θ ends with b of shape ``(act_dim,)``
    so the policy can output a constant action (needed in the Point maze).
    """

    def __init__(
        self, obs_dim: int, act_dim: int, low: np.ndarray, high: np.ndarray, bias: bool = False
    ):
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self.low = np.asarray(low, dtype=np.float64)
        self.high = np.asarray(high, dtype=np.float64)
        self.bias = bool(bias)
        self.num_params = self.act_dim * self.obs_dim + (self.act_dim if bias else 0)
        self._w = np.zeros((self.act_dim, self.obs_dim))
        self._b = np.zeros(self.act_dim)

    def initial_params(self, rng: np.random.Generator) -> np.ndarray:
        """θ_0 = 0, the usual start for linear ES policies."""
        return np.zeros(self.num_params)

    def set_params(self, theta: np.ndarray) -> None:
        theta = np.asarray(theta, dtype=np.float64)
        n = self.act_dim * self.obs_dim
        self._w = theta[:n].reshape(self.act_dim, self.obs_dim)
        if self.bias:
            self._b = theta[n:]

    def act(self, obs: np.ndarray) -> np.ndarray:
        """``obs`` normalised, shape ``(obs_dim,)`` → action ``(act_dim,)`` within bounds."""
        return np.minimum(np.maximum(self._w @ obs + self._b, self.low), self.high)


class MLPPolicy:
    """tanh MLP: hidden layers with tanh, a linear output clipped to the action bounds.

    θ packs, per layer, the weight matrix ``(out, in)`` then the bias ``(out,)``.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        low: np.ndarray,
        high: np.ndarray,
        hidden_sizes: Sequence[int] = (64, 64),
    ):
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self.low = np.asarray(low, dtype=np.float64)
        self.high = np.asarray(high, dtype=np.float64)
        sizes = [self.obs_dim, *[int(h) for h in hidden_sizes], self.act_dim]
        self.shapes = list(zip(sizes[1:], sizes[:-1], strict=True))
        self.num_params = sum(o * i + o for o, i in self.shapes)
        self._layers: list[tuple[np.ndarray, np.ndarray]] = []
        self.set_params(np.zeros(self.num_params))

    def initial_params(self, rng: np.random.Generator) -> np.ndarray:
        """Glorot-uniform weights, zero biases; the output layer scaled by 0.01."""
        parts = []
        for k, (o, i) in enumerate(self.shapes):
            limit = np.sqrt(6.0 / (o + i)) * (0.01 if k == len(self.shapes) - 1 else 1.0)
            parts += [rng.uniform(-limit, limit, size=o * i), np.zeros(o)]
        return np.concatenate(parts)

    def set_params(self, theta: np.ndarray) -> None:
        theta = np.asarray(theta, dtype=np.float64)
        self._layers, start = [], 0
        for o, i in self.shapes:
            w = theta[start : start + o * i].reshape(o, i)
            b = theta[start + o * i : start + o * i + o]
            self._layers.append((w, b))
            start += o * i + o

    def act(self, obs: np.ndarray) -> np.ndarray:
        h = obs
        for w, b in self._layers[:-1]:
            h = np.tanh(w @ h + b)
        w, b = self._layers[-1]
        return np.minimum(np.maximum(w @ h + b, self.low), self.high)


def make_policy(
    kind: str,
    obs_dim: int,
    act_dim: int,
    low: np.ndarray,
    high: np.ndarray,
    hidden_sizes: Sequence[int] = (64, 64),
    bias: bool = False,
) -> LinearPolicy | MLPPolicy:
    """``"linear"`` (optionally with a bias) or ``"mlp"`` (always with biases)."""
    if kind == "linear":
        return LinearPolicy(obs_dim, act_dim, low, high, bias)
    if kind == "mlp":
        return MLPPolicy(obs_dim, act_dim, low, high, hidden_sizes)
    raise ValueError(f"unknown policy {kind!r}; expected 'linear' or 'mlp'")
