"""First-order optimisers for the ES update, written for gradient *ascent*.

``step(theta, grad)`` returns the new parameters for an ascent direction ``grad`` (shape
``(P,)``). L2 weight decay subtracts ``l2 * theta`` from the gradient first, as in the ES
starter (Salimans et al. 2017). Their state is a dict of arrays and ints so a checkpoint
can store it without pickle and a resumed run continues bit-for-bit.
"""

from __future__ import annotations

import numpy as np

OPTIMIZERS = ("adam", "sgd")


class Adam:
    """Adam (Kingma & Ba 2015, Algorithm 1) in ascent form, the one Adam of the package.

    ``θ ← θ + lr · m̂ / (sqrt(v̂) + eps)`` with bias-corrected moments m̂ = m / (1 − β1^t),
    v̂ = v / (1 − β2^t), as in optax's ``adam``. The ES update uses it with a fixed ``lr``;
    the WD dual (Algorithm 1 of the paper) passes a per-step ``lr`` and :meth:`reset` s the
    moments at every update.
    """

    def __init__(
        self,
        num_params: int,
        lr: float,
        beta1: float = 0.9,
        beta2: float = 0.999,
        eps: float = 1e-8,
        l2: float = 0.0,
    ):
        self.lr, self.beta1, self.beta2, self.eps, self.l2 = lr, beta1, beta2, eps, l2
        self.m = np.zeros(num_params)
        self.v = np.zeros(num_params)
        self.t = 0

    def reset(self) -> None:
        """Forget the moments and the step count."""
        self.m = np.zeros_like(self.m)
        self.v = np.zeros_like(self.v)
        self.t = 0

    def step(self, theta: np.ndarray, grad: np.ndarray, lr: float | None = None) -> np.ndarray:
        """The parameters after one ascent step along ``grad``, shape ``(P,)`` (a new array)."""
        g = grad - self.l2 * theta if self.l2 else grad
        self.t += 1
        self.m = self.beta1 * self.m + (1.0 - self.beta1) * g
        self.v = self.beta2 * self.v + (1.0 - self.beta2) * (g * g)
        m_hat = self.m / (1.0 - self.beta1**self.t)
        v_hat = self.v / (1.0 - self.beta2**self.t)
        return theta + (self.lr if lr is None else lr) * m_hat / (np.sqrt(v_hat) + self.eps)

    def state_dict(self) -> dict:
        return {"m": self.m.copy(), "v": self.v.copy(), "t": self.t}

    def load_state_dict(self, state: dict) -> None:
        self.m = np.array(state["m"], dtype=np.float64)
        self.v = np.array(state["v"], dtype=np.float64)
        self.t = int(state["t"])


class SGD:
    """SGD with (heavy-ball) momentum in ascent form: v ← μv + g, θ ← θ + η v."""

    def __init__(self, num_params: int, lr: float, momentum: float = 0.9, l2: float = 0.0):
        self.lr, self.momentum, self.l2 = lr, momentum, l2
        self.velocity = np.zeros(num_params)
        self.t = 0

    def step(self, theta: np.ndarray, grad: np.ndarray) -> np.ndarray:
        g = grad - self.l2 * theta
        self.t += 1
        self.velocity = self.momentum * self.velocity + g
        return theta + self.lr * self.velocity

    def state_dict(self) -> dict:
        return {"velocity": self.velocity.copy(), "t": self.t}

    def load_state_dict(self, state: dict) -> None:
        self.velocity = np.array(state["velocity"], dtype=np.float64)
        self.t = int(state["t"])


def make_optimizer(name: str, num_params: int, lr: float, l2: float = 0.0) -> Adam | SGD:
    """``"adam"`` or ``"sgd"`` (momentum 0.9)."""
    if name == "adam":
        return Adam(num_params, lr, l2=l2)
    if name == "sgd":
        return SGD(num_params, lr, l2=l2)
    raise ValueError(f"unknown optimizer {name!r}; expected 'adam' or 'sgd'")
