"""TRPO with no, KL and Wasserstein trust regions (App. B.1, Fig. 8): an ask/tell learner.

Gradients by JAX, optimisers by optax, on the master only; rollout workers run the policy in
NumPy (:mod:`bges.gaussian`, :mod:`bges.streams`). One iteration::

    ask = learner.ask()          # the policy, frozen observation statistics, stream states
    results = ...                # workers: steps_per_iteration timesteps in num_streams
                                 # chunks, and the mean-action eval episodes
    result = learner.tell(ask, results)

``tell`` computes values and GAE advantages (γ = ``discount``, λ = ``gae_lambda``;
advantages normalised), updates the policy by the trust region, then fits the value network
(``vf_epochs`` epochs of minibatch Adam at ``vf_lr``). The surrogate is
L(θ) = E[A · π_θ(a|s) / π_old(a|s)] over the batch.

- ``trust_region = "kl"`` — TRPO as in the reference implementation the appendix used: the
  natural gradient by ``cg_iters`` conjugate-gradient steps on Fisher-vector products (the
  Hessian of the mean KL(π_old ‖ π_θ), plus ``cg_damping``), scaled to KL = ``max_kl``, and a
  backtracking line search of ``line_search_steps`` halvings that rejects a step whose KL
  exceeds 1.5 · ``max_kl`` or that does not improve the surrogate (then θ stays).
- ``trust_region = "wd"`` — the appendix's dual form: maximise L(θ) − β·WD_γ(π_old, π_θ) by
  T = ``dual_steps`` alternating steps: an Adam ascent step (rate ``dual_lr``; the gradient
  is Lemma C.2's) of the test functions, then an Adam step (``policy_lr``) of θ. The
  behaviour of a policy at a state s is its action distribution there, embedded by
  ``wd_action_samples`` actions
  (the concatenation-of-actions embedding: a = μ_old(s) + σ_old·ε for the old policy and
  a = μ_θ(s) + σ_θ·ε for π_θ, with the same ε drawn once per iteration — common random
  numbers, so the two embeddings coincide at θ = θ_old — and the WD term differentiated
  through these reparameterised actions). Each state
  has its own test functions λ1, λ2 (coefficients p1[s], p2[s] ∈ R^D on D = ``num_features``
  random features of the RBF kernel exp(−‖x − y‖²/σ²), σ = ``wd_kernel_width``: frequencies
  N(0, 2/σ²)), and the per-state duals (Eq. 12, cost ‖x − y‖²) are **averaged over the
  batch's states**: WD = (1/S) Σ_s WD_γ(π_old(·|s), π_θ(·|s)), all states at once as
  batched matrix products. The test functions start at 0 every iteration (the states change).
  With ``wd_states = K`` > 0 the WD term compares the policies on K states drawn from the
  batch each iteration (an unbiased estimate of the average; the surrogate keeps every
  state), which divides its cost by S / K.
- ``trust_region = "none"`` — the same T Adam steps on L(θ) alone.

Metrics (:class:`bges.records.IterationResult`): ``kl`` (mean KL(π_old ‖ π_new) over the
batch), ``wd`` (the aggregated WD estimate after the update; trust region ``wd`` only),
``policy_loss`` (−L at the new θ), ``value_loss`` (mean squared error of the value network
after its fit), ``entropy`` (of the new policy, per state), ``reward_mean`` (mean return of the
episodes that ended in the batch), ``eval_return`` (the mean-action policy's return, every
``eval_every`` iterations).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.flatten_util import ravel_pytree

from bges.jax_dual import dual_from_features, phi, wd_features
from bges.pg import PGLearner, mlp, to_jax
from bges.trust_regions import TRUST_REGIONS

__all__ = ["TRPO", "TRUST_REGIONS"]


class TRPO(PGLearner):
    """The learner of ``algo = "trpo"``; ``cfg`` is a validated Config.

    Args:
        cfg: run config (``trust_region``, ``steps_per_iteration``, ``num_streams``, …).
        obs_dim, act_dim: the env's observation and action sizes.
    """

    def __init__(self, cfg, obs_dim: int, act_dim: int):
        super().__init__(cfg, obs_dim, act_dim)
        self.wd_w, self.wd_b = wd_features(
            np.random.default_rng([cfg.seed, 0xD0A1]),
            act_dim,
            cfg.num_features,
            cfg.wd_kernel_width,
        )
        self._dual_opt = optax.adam(cfg.dual_lr)
        self._compile()

    def _compile(self) -> None:
        cfg = self.cfg
        surrogate, mean_kl = self.surrogate_fn, self.mean_kl_fn

        # the natural-gradient step works on the flat parameter vector
        _, unravel = ravel_pytree(to_jax(self.policy))
        self._unravel = unravel

        def flat_surrogate(flat, batch):
            return surrogate(unravel(flat), batch)

        def flat_kl(flat, old_log_std, batch):
            return mean_kl(unravel(flat), old_log_std, batch)

        def fisher_vector(flat0, v, old_log_std, batch):
            """(∇² KL(π_old ‖ π_θ) at θ_old) v + damping · v: the Fisher-vector product."""
            grad_kl = jax.grad(flat_kl)
            hv = jax.jvp(lambda f: grad_kl(f, old_log_std, batch), (flat0,), (v,))[1]
            return hv + cfg.cg_damping * v

        self._flat_surrogate = jax.jit(flat_surrogate)
        self._flat_surrogate_grad = jax.jit(jax.grad(flat_surrogate))
        self._flat_kl = jax.jit(flat_kl)
        self._fisher_vector = jax.jit(fisher_vector)

        w, b = jnp.asarray(self.wd_w, jnp.float32), jnp.asarray(self.wd_b, jnp.float32)
        gamma, beta, steps = cfg.gamma, cfg.beta, cfg.dual_steps

        def wd_update(params, opt_state, batch, eps, states):
            """T alternating steps (Alg. 1 / B.1): the test functions up by Adam on the
            per-state duals (their gradient is Lemma C.2's), then θ by its own Adam step.
            ``states`` (K,) are the rows whose behaviour the WD term compares."""
            obs_k = batch["obs"][states]
            x = batch["mean_old"][states][:, None, :] + jnp.exp(batch["log_std_old"]) * eps
            phi_x = phi(x, w, b)  # the old policy's samples are fixed within the iteration

            def wd_of(theta, duals):
                y = mlp(theta, obs_k)[:, None, :] + jnp.exp(theta["log_std"]) * eps
                return dual_from_features(duals[0], duals[1], phi_x, x, y, w, b, gamma)

            def step(carry, _):
                params, opt_state, duals, dual_state = carry
                grads = jax.grad(lambda d: -jnp.sum(wd_of(params, d)))(duals)
                updates, dual_state = self._dual_opt.update(grads, dual_state, duals)
                duals = optax.apply_updates(duals, updates)

                def loss(theta):
                    wd = jnp.mean(wd_of(theta, duals))
                    return -(surrogate(theta, batch) - beta * wd), wd

                (_, wd), grads = jax.value_and_grad(loss, has_aux=True)(params)
                updates, opt_state = self._pi_opt.update(grads, opt_state, params)
                return (optax.apply_updates(params, updates), opt_state, duals, dual_state), wd

            zeros = jnp.zeros((x.shape[0], w.shape[1]), x.dtype)
            duals = (zeros, zeros)  # (p1, p2) per state, from 0 every iteration
            init = (params, opt_state, duals, self._dual_opt.init(duals))
            (params, opt_state, _, _), wds = jax.lax.scan(step, init, None, length=steps)
            return params, opt_state, wds[-1]

        def adam_update(params, opt_state, batch):
            def step(carry, _):
                params, opt_state = carry
                grads = jax.grad(lambda t: -surrogate(t, batch))(params)
                updates, opt_state = self._pi_opt.update(grads, opt_state, params)
                return (optax.apply_updates(params, updates), opt_state), None

            (params, opt_state), _ = jax.lax.scan(step, (params, opt_state), None, length=steps)
            return params, opt_state

        self._wd_update = jax.jit(wd_update)
        self._adam_update = jax.jit(adam_update)

    def update_policy(self, old: dict, batch: dict) -> tuple[dict, dict]:
        cfg = self.cfg
        if cfg.trust_region == "kl":
            self._last_line_search = -1
            params = self._natural_step(old, batch)
            return params, {"line_search_step": self._last_line_search}
        if cfg.trust_region == "none":
            params, self.pi_state = self._adam_update(old, self.pi_state, batch)
            return params, {}
        batch = {**batch, "log_std_old": old["log_std"]}
        n = batch["obs"].shape[0]
        k = n if cfg.wd_states in (0, n) else min(cfg.wd_states, n)
        states = np.arange(n) if k == n else np.sort(self.rng.choice(n, size=k, replace=False))
        # the embedding's actions: one draw of ε per iteration, shared by π_old and π_θ
        shape = (k, cfg.wd_action_samples, batch["act"].shape[1])
        eps = jnp.asarray(self.rng.standard_normal(shape), jnp.float32)
        params, self.pi_state, wd = self._wd_update(
            old, self.pi_state, batch, eps, jnp.asarray(states)
        )
        return params, {"wd": float(wd), "beta": cfg.beta}

    def _natural_step(self, old: dict, batch: dict) -> dict:
        """TRPO's step: CG on Fisher-vector products, scaled to max_kl, line search."""
        cfg = self.cfg
        flat0, _ = ravel_pytree(old)
        log_std0 = old["log_std"]
        g = self._flat_surrogate_grad(flat0, batch)
        step = _conjugate_gradient(
            lambda v: self._fisher_vector(flat0, v, log_std0, batch), g, cfg.cg_iters
        )
        shs = 0.5 * float(step @ self._fisher_vector(flat0, step, log_std0, batch))
        if not shs > 0:
            return old
        full = step * math.sqrt(cfg.max_kl / shs)
        base = float(self._flat_surrogate(flat0, batch))
        for k in range(cfg.line_search_steps):
            candidate = flat0 + (0.5**k) * full
            kl = float(self._flat_kl(candidate, log_std0, batch))
            if kl <= 1.5 * cfg.max_kl and float(self._flat_surrogate(candidate, batch)) > base:
                self._last_line_search = k
                return self._unravel(candidate)
        return old


def _conjugate_gradient(matvec, b: jnp.ndarray, iters: int, tol: float = 1e-10) -> jnp.ndarray:
    """Solve A x = b for symmetric positive definite A given by ``matvec`` (CG)."""
    x = jnp.zeros_like(b)
    r = b
    p = b
    rr = float(r @ r)
    for _ in range(iters):
        ap = matvec(p)
        alpha = rr / float(p @ ap)
        x = x + alpha * p
        r = r - alpha * ap
        rr_new = float(r @ r)
        if rr_new < tol:
            break
        p = r + (rr_new / rr) * p
        rr = rr_new
    return x
