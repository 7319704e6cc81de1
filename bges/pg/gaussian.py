"""Gaussian MLP policies in NumPy: the forward pass rollout workers run for the policy-
gradient learners (:mod:`bges.pg.trpo`), which keep the same parameters as JAX arrays.

A policy is a dict of arrays: ``w0, b0, …, w{L}, b{L}`` of an MLP (tanh hidden units, or
ReLU ones with ``activation = "relu"``) from the (normalised) observation to the action
mean (``w_k`` of shape ``(in, out)``, so ``h @ w_k + b_k``) and a state-independent
``log_std`` of shape ``(act_dim,)``. Actions are sampled unclipped, a = μ(s) + σ·ε with
ε ~ N(0, I); the env receives them clipped to its bounds.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "ACTIVATIONS",
    "init_params",
    "log_prob",
    "mean_action",
    "num_layers",
    "sample",
    "sample_action",
]

_LOG_2PI = math.log(2.0 * math.pi)
ACTIVATIONS = ("tanh", "relu")


def _hidden(h: np.ndarray, activation: str) -> np.ndarray:
    return np.tanh(h) if activation == "tanh" else np.maximum(h, 0.0)


def num_layers(params: dict[str, np.ndarray]) -> int:
    """Number of affine layers of the mean network."""
    return sum(1 for k in params if k.startswith("w"))


def init_params(
    rng: np.random.Generator,
    obs_dim: int,
    act_dim: int,
    hidden_sizes: tuple[int, ...],
    out_scale: float = 0.01,
    log_std: float = 0.0,
    orthogonal: bool = False,
) -> dict[str, np.ndarray]:
    """Zero biases and Glorot-uniform weights (or, with ``orthogonal``, orthogonal ones with
    gain √2 as the single-file PPO uses), the output layer scaled by ``out_scale``.

    The value network of the learners is built by the same initialiser with
    ``act_dim = 1`` and ``out_scale = 1`` (its ``log_std`` is not used).
    """
    sizes = [obs_dim, *hidden_sizes, act_dim]
    params: dict[str, np.ndarray] = {}
    for k, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        last = k == len(sizes) - 2
        if orthogonal:
            q, r = np.linalg.qr(rng.standard_normal((max(n_in, n_out), min(n_in, n_out))))
            q = q * np.sign(np.diag(r))
            w = q if n_in >= n_out else q.T
            params[f"w{k}"] = (out_scale if last else math.sqrt(2.0)) * w[:n_in, :n_out]
        else:
            limit = math.sqrt(6.0 / (n_in + n_out))
            params[f"w{k}"] = (out_scale if last else 1.0) * rng.uniform(
                -limit, limit, size=(n_in, n_out)
            )
        params[f"b{k}"] = np.zeros(n_out)
    params["log_std"] = np.full(act_dim, float(log_std))
    return params


def mean_action(
    params: dict[str, np.ndarray], obs: np.ndarray, activation: str = "tanh"
) -> np.ndarray:
    """μ(s): ``obs`` (d,) or (n, d), normalised → (act_dim,) or (n, act_dim)."""
    h = np.asarray(obs, dtype=np.float64)
    last = num_layers(params) - 1
    for k in range(last):
        h = _hidden(h @ params[f"w{k}"] + params[f"b{k}"], activation)
    return h @ params[f"w{last}"] + params[f"b{last}"]


def log_prob(mean: np.ndarray, log_std: np.ndarray, action: np.ndarray) -> np.ndarray:
    """log N(action; mean, diag(exp(log_std)²)), summed over the last axis."""
    z = (action - mean) * np.exp(-log_std)
    return -0.5 * np.sum(z * z + 2.0 * log_std + _LOG_2PI, axis=-1)


def sample_action(
    params: dict[str, np.ndarray],
    obs: np.ndarray,
    rng: np.random.Generator,
    activation: str = "tanh",
) -> np.ndarray:
    """One action a = μ(s) + σ·ε for a normalised observation (d,)."""
    mean = mean_action(params, obs, activation)
    return mean + np.exp(params["log_std"]) * rng.standard_normal(mean.shape)


def sample(
    params: dict[str, np.ndarray],
    obs: np.ndarray,
    rng: np.random.Generator,
    activation: str = "tanh",
) -> tuple[np.ndarray, float]:
    """:func:`sample_action` and its log-probability."""
    action = sample_action(params, obs, rng, activation)
    mean = mean_action(params, obs, activation)
    return action, float(log_prob(mean, params["log_std"], action))
