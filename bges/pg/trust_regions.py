"""TRPO's trust regions (App. B.1, Fig. 8, Fig. 9) as objects of two kinds.

A *constrained* region (:class:`Constrained`) gives a divergence D(θ_old, θ) and a
Hessian-vector product of D at θ_old: TRPO maximises the surrogate L subject to D ≤
``bound`` by the natural step — conjugate gradient on H v (+ ``cg_damping`` v), the step
scaled to ½ sᵀHs = ``bound``, a backtracking line search that keeps D ≤ 1.5 · ``bound`` and
an improved L (:meth:`bges.pg.trpo.TRPO._natural_step`):

- ``kl`` — the mean KL(π_old ‖ π_θ) over the batch, H the Fisher matrix (the reference
  implementation's TRPO, ``max_kl``);
- ``w2_natural`` — the mean closed-form W2² of the diagonal Gaussians over the batch's states
  (whitened with ``wd_whiten``); at θ_old its Hessian is the Gauss–Newton matrix
  2(J_μᵀJ_μ + J_σᵀJ_σ)/n, applied as Jᵀ(J v) (``wd_step``);
- ``wd_natural`` — the debiased Sinkhorn divergence S_γ of the sampled actions
  (:class:`SampledWD`), its HVP forward-over-reverse through the unrolled, warm-started
  Sinkhorn iterations (``wd_step``).

A *penalty* region (:class:`Penalty`) gives a penalty D that ``policy_steps`` Adam steps of θ on
−(L − β·D) differentiate, the state of its estimator within one update (warm-started
potentials, test functions) and the estimate of D that is reported, line-searched
(``max_wd``) and read by β's rule (:class:`~bges.common.schedules.TargetBeta`, PPO's adaptive
penalty, on ``beta_target``):

- ``wd`` — WD_γ (or S_γ, ``wd_debias``) of the sampled actions, by the log-partition dual
  (``wd_dual = "log_partition"``, :class:`SampledWD`) or B.1's random-feature exp form
  (``"exp"``);
- ``w2_gaussian`` — the closed-form W2² of the Gaussians (no estimator);
- ``kl_penalty`` — the mean KL (PPO's adaptive-KL variant: the first-order control);
- ``wd_particles`` — Fig. 9's particle method, WD_γ's gradient by Sinkhorn on particles;
- ``none`` — no penalty (plain surrogate ascent).

Every function here is pure (JAX, jitted by the learner); θ is the policy's parameter dict
(``w_k``, ``b_k``, ``log_std``). What a region compares is a :class:`Sample`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import optax

from bges.behavior.jax_dual import (
    dual_from_features,
    gaussian_w2,
    phi,
    semi_dual,
    sinkhorn,
    sinkhorn_potential,
    sqeuclidean_cost,
)
from bges.pg.learner import mlp
from bges.pg.settings import CONSTRAINED_REGIONS, PENALTY_REGIONS, TRUST_REGIONS

__all__ = [
    "CONSTRAINED_REGIONS",
    "PENALTY_REGIONS",
    "REGIONS",
    "TRUST_REGIONS",
    "Constrained",
    "Penalty",
    "Sample",
    "SampledWD",
    "make_region",
    "new_actions",
    "old_actions",
    "rkhs_smooth",
]


class Sample(NamedTuple):
    """What one update's trust region compares.

    ``batch``: the update's batch (``obs`` (n, o), ``mean_old`` (n, a), ``log_std_old``
    (a,), …); ``states`` (K,): the rows whose behaviour a sampled estimator compares;
    ``eps`` (K, M, a): the embedding's noise, one draw per iteration shared by π_old
    (a = μ_old(s) + σ_old·ε) and π_θ (a = μ_θ(s) + σ_θ·ε) — common random numbers, so the two
    embeddings coincide at θ = θ_old."""

    batch: dict
    states: jnp.ndarray
    eps: jnp.ndarray


def old_actions(s: Sample) -> jnp.ndarray:
    """π_old's embedding actions at the K states, μ_old(s) + σ_old·ε: (K, M, a)."""
    b = s.batch
    return b["mean_old"][s.states][:, None, :] + jnp.exp(b["log_std_old"]) * s.eps


def new_actions(theta: dict, s: Sample) -> jnp.ndarray:
    """π_θ's embedding actions at the K states, with π_old's ε: (K, M, a)."""
    return mlp(theta, s.batch["obs"][s.states])[:, None, :] + jnp.exp(theta["log_std"]) * s.eps


def _scale(cfg, s: Sample) -> jnp.ndarray:
    """Action units of a cost: π_old's standard deviations (``wd_whiten``) or raw."""
    std = jnp.exp(s.batch["log_std_old"])
    return std if cfg.wd_whiten else jnp.ones_like(std)


class Constrained:
    """A constrained trust region: D(θ_old, θ) and its curvature at θ_old.

    ``prepare`` returns what D needs from θ_old within an update (a warm start; None when
    nothing); ``divergence`` is D(θ_old, θ) (a scalar); ``hvp`` the Hessian-vector product of
    D at θ_old on flat vectors — by default forward-over-reverse of ``divergence``."""

    kind: ClassVar[str] = "constrained"
    #: whether the region compares the sampled actions of :class:`Sample` (else the batch alone)
    samples: ClassVar[bool] = False
    #: the bound of the natural step, ½ sᵀHs = bound (``max_kl`` or ``wd_step``)
    bound: float

    def prepare(self, old: dict, s: Sample) -> Any:
        return None

    def divergence(self, theta: dict, s: Sample, aux: Any) -> jnp.ndarray:
        raise NotImplementedError

    def hvp(self, unravel: Callable, flat0: jnp.ndarray, s: Sample, aux: Any) -> Callable:
        """v ↦ ∇²D(θ_old) v on flat parameter vectors (P,) → (P,)."""
        _, hessian_vector = jax.linearize(
            jax.grad(lambda f: self.divergence(unravel(f), s, aux)), flat0
        )
        return hessian_vector


class Penalty:
    """A penalty trust region: D to subtract β times from the surrogate.

    ``start`` gives the estimator's state at θ_old (a pytree; None when it has none),
    ``refine`` moves it to θ before each policy step (the test functions' steps of Alg. 1),
    ``penalty`` is the D that the policy step differentiates at that state, ``estimate`` the
    value of D that is reported, line-searched and read by β's rule (None: the region
    measures nothing)."""

    kind: ClassVar[str] = "penalty"
    samples: ClassVar[bool] = True
    measures: ClassVar[bool] = True

    def start(self, old: dict, s: Sample) -> Any:
        return None

    def refine(self, state: Any, theta: dict, s: Sample) -> Any:
        return state

    def penalty(self, theta: dict, s: Sample, state: Any) -> jnp.ndarray:
        raise NotImplementedError

    def estimate(self, theta: dict, s: Sample, state: Any) -> jnp.ndarray:
        return self.penalty(theta, s, state)


# -- the KL -------------------------------------------------------------------------------


class KL(Constrained):
    """``kl``: the mean KL(π_old ‖ π_θ) over the batch, bounded by ``max_kl``."""

    def __init__(self, cfg, mean_kl: Callable):
        self.bound, self._mean_kl = cfg.max_kl, mean_kl

    def divergence(self, theta, s, aux):
        return self._mean_kl(theta, s.batch["log_std_old"], s.batch)


class KLPenalty(Penalty):
    """``kl_penalty``: the mean KL as the penalty (PPO's adaptive-KL variant)."""

    samples = False

    def __init__(self, cfg, mean_kl: Callable):
        self._mean_kl = mean_kl

    def penalty(self, theta, s, state):
        return self._mean_kl(theta, s.batch["log_std_old"], s.batch)


class NoPenalty(Penalty):
    """``none``: surrogate ascent alone."""

    samples = False
    measures = False

    def penalty(self, theta, s, state):
        return jnp.zeros(())


# -- the closed-form W2² of the Gaussians -------------------------------------------------


class W2Gaussian(Penalty):
    """``w2_gaussian``: the mean W2²(π_old(·|s), π_θ(·|s)) over the K states, closed form."""

    def __init__(self, cfg):
        self.cfg = cfg

    def penalty(self, theta, s, state):
        b, k = s.batch, s.states
        mean = mlp(theta, b["obs"][k])
        w2 = gaussian_w2(b["mean_old"][k], b["log_std_old"], mean, theta["log_std"],
                         _scale(self.cfg, s))  # fmt: skip
        return jnp.mean(w2)


class W2Natural(Constrained):
    """``w2_natural``: the mean closed-form W2² over every state of the batch, bounded by
    ``wd_step``; its HVP is the Gauss–Newton product 2(J_μᵀJ_μ + J_σᵀJ_σ)v/n (exact at θ_old,
    where the residuals μ_θ − μ_old and σ_θ − σ_old vanish)."""

    def __init__(self, cfg):
        self.cfg, self.bound = cfg, cfg.wd_step

    def _moments(self, theta, s):
        """μ_θ(s) (n, a) and σ_θ (a,), in the cost's units."""
        scale = _scale(self.cfg, s)
        return mlp(theta, s.batch["obs"]) / scale, jnp.exp(theta["log_std"]) / scale

    def divergence(self, theta, s, aux):
        b = s.batch
        w2 = gaussian_w2(b["mean_old"], b["log_std_old"], mlp(theta, b["obs"]), theta["log_std"],
                         _scale(self.cfg, s))  # fmt: skip
        return jnp.mean(w2)

    def hvp(self, unravel, flat0, s, aux):
        moments = lambda f: self._moments(unravel(f), s)  # noqa: E731
        _, jvp = jax.linearize(moments, flat0)
        _, vjp = jax.vjp(moments, flat0)
        n = s.batch["obs"].shape[0]

        def gauss_newton(v):
            j_mu, j_sigma = jvp(v)  # (n, a), (a,): J v
            (g,) = vjp((2.0 / n * j_mu, 2.0 * j_sigma))  # Jᵀ of the mean over states
            return g

        return gauss_newton


# -- the WD_γ of the sampled actions by the log-partition dual -----------------------------


class SampledWD:
    """WD_γ(π_old(·|s), π_θ(·|s)) of the M sampled actions per state (cost ‖x − y‖², in
    π_old's standard deviations with ``wd_whiten``), averaged over the K states — or, with
    ``wd_debias``, the Sinkhorn divergence S_γ = WD_γ(π_old, π_θ) − ½ WD_γ(π_old, π_old) −
    ½ WD_γ(π_θ, π_θ), which is 0 at θ_old and does not pay a narrower policy.

    Each term is the log-partition dual with λ1 on the first set's samples and λ2 its soft
    c-transform (:func:`~bges.behavior.jax_dual.semi_dual`), λ1 by Sinkhorn — an exact block
    ascent of the same dual (:func:`~bges.behavior.jax_dual.sinkhorn_potential`). The
    potentials ``duals`` = (λ1 of WD_γ(π_old, π_θ), λ1 of WD_γ(π_θ, π_θ)), each (K, M), and
    ``f_xx`` (K, M), λ1 of WD_γ(π_old, π_old), are warm starts carried between evaluations."""

    def __init__(self, cfg):
        self.cfg = cfg
        m = cfg.wd_action_samples
        self.log_w = jnp.full((m,), -jnp.log(m))
        self.uniform = jnp.exp(self.log_w)

    def samples(self, theta: dict, s: Sample) -> tuple[jnp.ndarray, jnp.ndarray]:
        """π_old's and π_θ's actions at the K states, in cost units: (K, M, a) each."""
        scale = _scale(self.cfg, s)
        return old_actions(s) / scale, new_actions(theta, s) / scale

    def _solve(self, f, a, c, iters):
        cost = sqeuclidean_cost(a, c)
        return sinkhorn_potential(f, cost, self.log_w, self.log_w, self.cfg.gamma, iters)

    def _value(self, f, a, c):
        cost = sqeuclidean_cost(a, c)
        return semi_dual(f, cost, self.log_w, self.uniform, self.uniform, self.cfg.gamma)

    def refine(self, duals, x, y, iters: int):
        """The potentials after ``iters`` more Sinkhorn iterations at the samples x, y."""
        f_xy, f_yy = duals
        f_yy = self._solve(f_yy, y, y, iters) if self.cfg.wd_debias else f_yy
        return self._solve(f_xy, x, y, iters), f_yy

    def divergence(self, duals, f_xx, x, y) -> jnp.ndarray:
        """Mean over states of WD_γ(π_old, π_θ), or of S_γ when debiased: () ."""
        f_xy, f_yy = duals
        d = self._value(f_xy, x, y)
        if self.cfg.wd_debias:
            d = d - 0.5 * self._value(f_xx, x, x) - 0.5 * self._value(f_yy, y, y)
        return jnp.mean(d)

    def start(self, theta: dict, s: Sample):
        """(duals, f_xx) solved from 0 at θ (``sinkhorn_iters`` iterations)."""
        x, y = self.samples(theta, s)
        zeros = jnp.zeros(x.shape[:2], x.dtype)
        f_xx = self._solve(zeros, x, x, self.cfg.sinkhorn_iters)
        return self.refine((zeros, zeros), x, y, self.cfg.sinkhorn_iters), f_xx

    def zeros(self, s: Sample):
        """(duals, f_xx) all 0: a start from nothing."""
        zeros = jnp.zeros(s.eps.shape[:2], s.eps.dtype)
        return (zeros, zeros), zeros

    def estimate(self, theta: dict, s: Sample, state) -> jnp.ndarray:
        """D at θ after ``sinkhorn_iters`` iterations warm-started from ``state`` = (duals,
        f_xx): the exact WD_γ (or S_γ) of the samples."""
        duals, f_xx = state
        x, y = self.samples(theta, s)
        return self.divergence(self.refine(duals, x, y, self.cfg.sinkhorn_iters), f_xx, x, y)


class WDPenalty(Penalty):
    """``wd`` with ``wd_dual = "log_partition"``: the potentials solved at θ_old, refined by
    ``ao_steps`` Sinkhorn iterations before every policy step; the policy step differentiates
    the dual at fixed potentials (the envelope gradient)."""

    def __init__(self, cfg):
        self.cfg, self.wd = cfg, SampledWD(cfg)

    def start(self, old, s):
        return self.wd.start(old, s)

    def refine(self, state, theta, s):
        duals, f_xx = state
        x, y = self.wd.samples(theta, s)
        return self.wd.refine(duals, x, y, self.cfg.ao_steps), f_xx

    def penalty(self, theta, s, state):
        duals, f_xx = state
        x, y = self.wd.samples(theta, s)
        return self.wd.divergence(duals, f_xx, x, y)

    def estimate(self, theta, s, state):
        return self.wd.estimate(theta, s, state)


class WDNatural(Constrained):
    """``wd_natural``: S_γ (or WD_γ) of the sampled actions, bounded by ``wd_step``; D at θ
    is ``sinkhorn_iters`` Sinkhorn iterations warm-started from the potentials solved at
    θ_old, so its HVP is forward-over-reverse through those unrolled iterations."""

    samples = True

    def __init__(self, cfg):
        self.bound, self.wd = cfg.wd_step, SampledWD(cfg)

    def prepare(self, old, s):
        return self.wd.start(old, s)

    def divergence(self, theta, s, aux):
        return self.wd.estimate(theta, s, aux)


# -- B.1's random-feature estimator and Fig. 9's particles --------------------------------


class ExpWDPenalty(Penalty):
    """``wd`` with ``wd_dual = "exp"``: B.1 as 0.2 shipped it — per-state test functions
    linear in ``num_features`` random RBF features (σ = ``wd_kernel_width``) on the exp form
    (Eq. 12), ``ao_steps`` Adam steps (``dual_lr``) before each policy step, from 0 every
    update. Its estimate is the exact WD_γ of the samples (:class:`SampledWD` from 0)."""

    def __init__(self, cfg, features: tuple):
        self.cfg, self.wd = cfg, SampledWD(cfg)
        self.w, self.b = (jnp.asarray(a, jnp.float32) for a in features)
        self._opt = optax.adam(cfg.dual_lr)

    def _dual(self, theta, s, duals):
        x, y = old_actions(s), new_actions(theta, s)
        return dual_from_features(duals[0], duals[1], phi(x, self.w, self.b), x, y, self.w,
                                  self.b, self.cfg.gamma)  # fmt: skip

    def start(self, old, s):
        zeros = jnp.zeros((s.eps.shape[0], self.w.shape[1]), s.eps.dtype)
        duals = (zeros, zeros)  # (p1, p2) per state, from 0 every update
        return duals, self._opt.init(duals)

    def refine(self, state, theta, s):
        duals, opt_state = state
        for _ in range(self.cfg.ao_steps):  # T test-function steps per policy step
            grads = jax.grad(lambda d: -jnp.sum(self._dual(theta, s, d)))(duals)
            updates, opt_state = self._opt.update(grads, opt_state, duals)
            duals = optax.apply_updates(duals, updates)
        return duals, opt_state

    def penalty(self, theta, s, state):
        return jnp.mean(self._dual(theta, s, state[0]))

    def estimate(self, theta, s, state):
        return self.wd.estimate(theta, s, self.wd.zeros(s))


class ParticlePenalty(Penalty):
    """``wd_particles`` (Fig. 9): WD_γ's gradient by the particle approximation (Zhang et
    al. 2018) — M particles per state, each state's entropic plan by Sinkhorn, the envelope
    gradient ∂WD/∂y_j = 2 Σ_i π_ij (y_j − x_i) smoothed by an RBF kernel whose width is the
    particles' mean distance, pulled back to θ through the reparameterised particles. The
    penalty is the surrogate ⟨stop_grad(smoothed force), y(θ)⟩ / K, whose θ-gradient is that
    pull-back; the estimate is the Sinkhorn value."""

    def __init__(self, cfg):
        self.cfg = cfg

    def penalty(self, theta, s, state):
        y = new_actions(theta, s)
        fixed = jax.lax.stop_gradient(y)
        x = old_actions(s)
        plan, _ = sinkhorn(x, fixed, self.cfg.gamma, self.cfg.sinkhorn_iters)
        force = 2.0 * (fixed * plan.sum(1)[..., None] - jnp.einsum("kij,kia->kja", plan, x))
        smoothed = jax.lax.stop_gradient(rkhs_smooth(fixed, force))
        return jnp.sum(smoothed * y) / y.shape[0]

    def estimate(self, theta, s, state):
        y = new_actions(theta, s)
        return jnp.mean(sinkhorn(old_actions(s), y, self.cfg.gamma, self.cfg.sinkhorn_iters)[1])


def rkhs_smooth(y: jnp.ndarray, force: jnp.ndarray) -> jnp.ndarray:
    """Kernel-average each state's per-particle gradients (S, M, a) with the RBF kernel
    exp(−‖y_j − y_k‖²/h²), h = the mean distance between that state's particles."""
    d2 = jnp.sum((y[:, :, None, :] - y[:, None, :, :]) ** 2, axis=-1)
    m = y.shape[1]
    h2 = (jnp.sum(jnp.sqrt(d2 + 1e-12), axis=(1, 2)) / (m * (m - 1))) ** 2 + 1e-12
    kernel = jnp.exp(-d2 / h2[:, None, None])
    return jnp.einsum("sjk,ska->sja", kernel, force) / jnp.sum(kernel, axis=2)[..., None]


#: each trust region's object from (cfg, the learner's mean KL, B.1's random features)
REGIONS: dict[str, Callable] = {
    "kl": lambda cfg, mean_kl, features: KL(cfg, mean_kl),
    "w2_natural": lambda cfg, mean_kl, features: W2Natural(cfg),
    "wd_natural": lambda cfg, mean_kl, features: WDNatural(cfg),
    "wd": lambda cfg, mean_kl, features: (
        WDPenalty(cfg) if cfg.wd_dual == "log_partition" else ExpWDPenalty(cfg, features)
    ),
    "w2_gaussian": lambda cfg, mean_kl, features: W2Gaussian(cfg),
    "kl_penalty": lambda cfg, mean_kl, features: KLPenalty(cfg, mean_kl),
    "wd_particles": lambda cfg, mean_kl, features: ParticlePenalty(cfg),
    "none": lambda cfg, mean_kl, features: NoPenalty(),
}


def make_region(cfg, mean_kl: Callable, features: tuple) -> Constrained | Penalty:
    """The trust region of ``cfg.trust_region``; ``mean_kl(θ, log_std_old, batch)`` is the
    learner's mean KL, ``features`` (W (a, D), b (D,)) B.1's random features."""
    return REGIONS[cfg.trust_region](cfg, mean_kl, features)
