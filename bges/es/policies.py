"""Deterministic policies over one flat parameter vector, and observation normalisation.

A policy object knows the shapes; the parameters live outside it in a flat float64 vector
θ of shape ``(num_params,)`` so ES can perturb them as θ + σε. Observations are normalised
with the master's running statistics (frozen for an iteration) before the policy sees
them; actions are clipped to the action space's bounds.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from bges.common.running_stat import STD_FLOOR, RunningStat

__all__ = ["STD_FLOOR", "LinearPolicy", "MLPPolicy", "RunningStat", "make_policy"]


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

    def act_into(self, obs: np.ndarray, out: np.ndarray) -> np.ndarray:
        """:meth:`act` written into ``out`` (act_dim,) float64, bit for bit, allocating
        nothing; returns ``out``."""
        np.matmul(self._w, obs, out=out)
        np.add(out, self._b, out=out)
        np.maximum(out, self.low, out=out)
        return np.minimum(out, self.high, out=out)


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
        self._hidden = [np.empty(o) for o, _ in self.shapes[:-1]]  # act_into's activations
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

    def act_into(self, obs: np.ndarray, out: np.ndarray) -> np.ndarray:
        """:meth:`act` written into ``out`` (act_dim,) float64, bit for bit, through hidden
        buffers made once; returns ``out``."""
        h = obs
        for (w, b), buf in zip(self._layers[:-1], self._hidden, strict=True):
            np.matmul(w, h, out=buf)
            np.add(buf, b, out=buf)
            h = np.tanh(buf, out=buf)
        w, b = self._layers[-1]
        np.matmul(w, h, out=out)
        np.add(out, b, out=out)
        np.maximum(out, self.low, out=out)
        return np.minimum(out, self.high, out=out)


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
