"""TRPO with no, KL and Wasserstein trust regions (App. B.1, Fig. 8): an ask/tell learner.

Gradients by JAX, optimisers by optax, on the master only; rollout workers run the policy in
NumPy (:mod:`bges.pg.gaussian`, :mod:`bges.pg.streams`). One iteration::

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
- ``trust_region = "wd"`` — the appendix's dual form: maximise L(θ) − β·D(π_old, π_θ) by
  T = ``dual_steps`` Adam steps of θ (``policy_lr``). The behaviour of a policy at a state s
  is its action distribution there, embedded by ``wd_action_samples`` actions (a = μ_old(s)
  + σ_old·ε for the old policy and a = μ_θ(s) + σ_θ·ε for π_θ, with the same ε drawn once per
  iteration — common random numbers, so the two embeddings coincide at θ = θ_old — and the
  term differentiated through these reparameterised actions), and D averages the per-state
  distances over the batch's states: D = (1/K) Σ_s D_s. The estimator (``wd_dual``):

  - ``"log_partition"`` (the default): each state's WD_γ (cost ‖x − y‖²) by the
    log-partition dual with λ1 on π_old's samples and λ2 its soft c-transform
    (:func:`~bges.behavior.jax_dual.semi_dual`), λ1 solved by Sinkhorn — an exact block
    ascent of the same dual — from 0 at θ_old (``sinkhorn_iters``) and refined by
    ``ao_steps`` iterations before every policy step (warm-started across steps). This is
    the exact WD_γ of the samples and, at fixed λ1, the envelope gradient; within 2 % and
    5 % of POT's at the shipped settings (``tests/test_exact_dual.py``).
    ``wd_debias``: the Sinkhorn divergence S_γ = WD_γ(π_old, π_θ) − ½ WD_γ(π_old, π_old) −
    ½ WD_γ(π_θ, π_θ), the self terms by the same estimator, which is 0 at θ_old and does not
    pay a narrower policy (WD_γ does: results/trpo). ``wd_whiten``: actions in π_old's
    standard deviations, so β means the same at every policy width;
  - ``"exp"``: B.1 as 0.2 shipped it — test functions linear in D = ``num_features``
    random features of the RBF kernel exp(−‖x − y‖²/σ²) (σ = ``wd_kernel_width``), one per
    state, on the exp form (Eq. 12), ``ao_steps`` Adam steps (``dual_lr``) before each
    policy step, from 0 every iteration.

  With ``wd_states = K`` > 0 the term compares the policies on K states drawn from the
  batch each iteration (an unbiased estimate of the average; the surrogate keeps every
  state). ``beta_target`` > 0 adapts β after every update as PPO's KL penalty does (×2 if
  the update's ``beta_target_on`` — its KL or D — exceeds 1.5 · target, ÷2 below target /
  1.5; :class:`~bges.common.schedules.TargetBeta`), and ``max_wd`` > 0 is the appendix's
  line search: the update is halved until D(π_old, π_new) − D(π_old, π_old) ≤ ``max_wd``.
- ``trust_region = "w2_gaussian"`` — the control with no estimator: the same steps on
  L(θ) − β·W2²(π_old(·|s), π_θ(·|s)) averaged over the K states, W2² between the diagonal
  Gaussians in closed form (whitened with ``wd_whiten``), with the same β adaptation and
  line search.
- ``trust_region = "wd_particles"`` — Fig. 9's particle method (below).
- ``trust_region = "none"`` — the same T Adam steps on L(θ) alone.

Metrics (:class:`bges.common.records.IterationResult`): ``kl`` (mean KL(π_old ‖ π_new) over the
batch), ``wd`` (D(π_old, π_new) at the policy the update ended at), ``beta`` (the β of the
update),
``policy_loss`` (−L at the new θ), ``value_loss`` (mean squared error of the value network
after its fit), ``entropy`` (of the new policy, per state), ``reward_mean`` (mean return of the
episodes that ended in the batch), ``eval_return`` (the mean-action policy's return, every
``eval_every`` iterations).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.flatten_util import ravel_pytree

from bges.behavior.jax_dual import (
    dual_from_features,
    dual_per_state,
    gaussian_w2,
    phi,
    semi_dual,
    sinkhorn,
    sinkhorn_potential,
    sqeuclidean_cost,
    wd_features,
)
from bges.common.schedules import TargetBeta
from bges.pg.learner import PGLearner, mlp, to_jax
from bges.pg.settings import TRUST_REGIONS

# dual_per_state, sinkhorn, wd_features: re-exported (docs/api.md); they live in jax_dual
__all__ = ["TRPO", "TRUST_REGIONS", "dual_per_state", "rkhs_smooth", "sinkhorn", "wd_features"]

_CG_RESIDUAL = 1e-5  # CG stops early once ‖r‖ is below this (‖r‖² < 1e-10)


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
        self.penalty = TargetBeta(cfg.beta, cfg.beta_target)  # β, adapted if beta_target > 0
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

        def natural_step(flat0, old_log_std, batch):
            """TRPO's step, compiled whole: the natural gradient F⁻¹g by CG on Fisher-vector
            products (F = ∇² KL(π_old ‖ π_θ) at θ_old, plus damping), scaled to KL =
            max_kl, then every halving of the line search at once; the first that keeps KL
            within 1.5 · max_kl and improves the surrogate wins. Returns (θ (flat), its
            halving k, or −1 and θ_old when none passes)."""
            g = jax.grad(flat_surrogate)(flat0, batch)
            _, hessian_vector = jax.linearize(
                jax.grad(lambda f: flat_kl(f, old_log_std, batch)), flat0
            )

            def fisher_vector(v):
                return hessian_vector(v) + cfg.cg_damping * v

            step, _ = jax.scipy.sparse.linalg.cg(
                fisher_vector, g, tol=0.0, atol=_CG_RESIDUAL, maxiter=cfg.cg_iters
            )
            shs = 0.5 * step @ fisher_vector(step)
            full = step * jnp.sqrt(cfg.max_kl / jnp.where(shs > 0, shs, 1.0))
            halvings = 0.5 ** jnp.arange(cfg.line_search_steps, dtype=flat0.dtype)
            candidates = flat0 + halvings[:, None] * full
            kls = jax.vmap(flat_kl, (0, None, None))(candidates, old_log_std, batch)
            gains = jax.vmap(flat_surrogate, (0, None))(candidates, batch)
            passes = (kls <= 1.5 * cfg.max_kl) & (gains > flat_surrogate(flat0, batch))
            passes = passes & (shs > 0)  # a NaN or non-positive curvature: no step
            k = jnp.argmax(passes)
            found = jnp.any(passes)
            return jnp.where(found, candidates[k], flat0), jnp.where(found, k, -1)

        self._flat_surrogate = self._jit("flat_surrogate", flat_surrogate)
        self._natural_step = self._jit("natural_step", natural_step)

        w, b = jnp.asarray(self.wd_w, jnp.float32), jnp.asarray(self.wd_b, jnp.float32)
        gamma, steps = cfg.gamma, cfg.dual_steps

        def wd_update(params, opt_state, batch, eps, states, beta):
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
                for _ in range(cfg.ao_steps):  # T test-function steps per policy step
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
            (params, opt_state, duals, _), _ = jax.lax.scan(step, init, None, length=steps)
            return params, opt_state, duals

        # -- the log-partition dual on the samples (wd_dual = "log_partition") -------------
        m = cfg.wd_action_samples
        log_w = jnp.full((m,), -jnp.log(m))
        uniform = jnp.exp(log_w)

        def scale_of(batch):
            """Action units of the cost: π_old's standard deviations (whitened) or raw."""
            std = jnp.exp(batch["log_std_old"])
            return std if cfg.wd_whiten else jnp.ones_like(std)

        def samples(theta, batch, eps, states):
            """π_old's and π_θ's actions at the K states, in cost units: (K, M, a) each."""
            scale = scale_of(batch)
            x = batch["mean_old"][states][:, None, :] + jnp.exp(batch["log_std_old"]) * eps
            y = mlp(theta, batch["obs"][states])[:, None, :] + jnp.exp(theta["log_std"]) * eps
            return x / scale, y / scale

        def solve(f, a, c, iters):
            return sinkhorn_potential(f, sqeuclidean_cost(a, c), log_w, log_w, gamma, iters)

        def value(f, a, c):
            return semi_dual(f, sqeuclidean_cost(a, c), log_w, uniform, uniform, gamma)

        def refine(duals, x, y, iters):
            """The potentials (λ1 of WD_γ(π_old, π_θ), and of WD_γ(π_θ, π_θ) when debiased)
            after ``iters`` more Sinkhorn iterations at the current samples."""
            f_xy, f_yy = duals
            return solve(f_xy, x, y, iters), (solve(f_yy, y, y, iters) if cfg.wd_debias else f_yy)

        def divergence(duals, f_xx, x, y):
            """Mean over states of WD_γ(π_old, π_θ), or of S_γ when debiased (K,) → ()."""
            f_xy, f_yy = duals
            d = value(f_xy, x, y)
            if cfg.wd_debias:
                d = d - 0.5 * value(f_xx, x, x) - 0.5 * value(f_yy, y, y)
            return jnp.mean(d)

        def start_duals(theta, batch, eps, states):
            """λ1 of each term solved from 0 at θ (``sinkhorn_iters`` iterations)."""
            x, y = samples(theta, batch, eps, states)
            zeros = jnp.zeros(x.shape[:2], x.dtype)
            f_xx = solve(zeros, x, x, cfg.sinkhorn_iters)
            return refine((zeros, zeros), x, y, cfg.sinkhorn_iters), f_xx

        def exact_wd(theta, batch, eps, states, duals, f_xx):
            """The estimate at θ after ``sinkhorn_iters`` iterations warm-started from
            ``duals``: the reported WD and the line search's."""
            x, y = samples(theta, batch, eps, states)
            duals = refine(duals, x, y, cfg.sinkhorn_iters)
            return divergence(duals, f_xx, x, y), duals

        def w2_of(theta, batch, states):
            """Mean over the K states of W2²(π_old(·|s), π_θ(·|s)), closed form."""
            obs = batch["obs"][states]
            return jnp.mean(gaussian_w2(batch["mean_old"][states], batch["log_std_old"],
                                        mlp(theta, obs), theta["log_std"],
                                        scale_of(batch)))  # fmt: skip

        def penalised_update(params, opt_state, batch, eps, states, beta):
            """``dual_steps`` Adam steps of θ on −(L − β·D), D the log-partition WD_γ (or
            S_γ) with its potentials refined by ``ao_steps`` Sinkhorn iterations before each
            step, or the closed-form W2² (``w2_gaussian``). Returns θ, the optimiser state,
            the potentials (warm start of the final estimate) and λ1 of WD_γ(π_old, π_old)."""
            gaussian = cfg.trust_region == "w2_gaussian"
            if gaussian:
                duals, f_xx = (jnp.zeros(()), jnp.zeros(())), jnp.zeros(())
            else:
                duals, f_xx = start_duals(params, batch, eps, states)

            def step(carry, _):
                params, opt_state, duals = carry
                if not gaussian:
                    x, y = samples(params, batch, eps, states)
                    duals = refine(duals, x, y, cfg.ao_steps)

                def loss(theta):
                    if gaussian:
                        d = w2_of(theta, batch, states)
                    else:
                        x, y = samples(theta, batch, eps, states)
                        d = divergence(duals, f_xx, x, y)
                    return -(surrogate(theta, batch) - beta * d)

                grads = jax.grad(loss)(params)
                updates, opt_state = self._pi_opt.update(grads, opt_state, params)
                return (optax.apply_updates(params, updates), opt_state, duals), None

            init = (params, opt_state, duals)
            (params, opt_state, duals), _ = jax.lax.scan(step, init, None, length=steps)
            return params, opt_state, duals, f_xx

        def particles_of(theta, batch, eps, states):
            return mlp(theta, batch["obs"][states])[:, None, :] + jnp.exp(theta["log_std"]) * eps

        def particle_wd(theta, batch, eps, states):
            """Mean over states of WD_γ(π_old, π_θ) by Sinkhorn on the particles."""
            x = batch["mean_old"][states][:, None, :] + jnp.exp(batch["log_std_old"]) * eps
            return jnp.mean(sinkhorn(x, particles_of(theta, batch, eps, states), gamma,
                                     cfg.sinkhorn_iters)[1])  # fmt: skip

        def particle_update(params, opt_state, batch, eps, states, beta):
            """``dual_steps`` policy steps on L − β·WD_γ, the WD's gradient by the particle
            approximation (Zhang et al. 2018): M particles per state, the transport plan of
            each state's entropic OT by Sinkhorn, the envelope gradient ∂WD/∂y_j =
            2 Σ_i π_ij (y_j − x_i) smoothed by an RBF kernel whose width is the particles'
            mean distance, pulled back to θ through the reparameterised particles."""
            x = batch["mean_old"][states][:, None, :] + jnp.exp(batch["log_std_old"]) * eps

            def step(carry, _):
                params, opt_state = carry
                y, pullback = jax.vjp(lambda t: particles_of(t, batch, eps, states), params)
                plan, wd = sinkhorn(x, y, gamma, cfg.sinkhorn_iters)
                force = 2.0 * (y * plan.sum(1)[..., None] - jnp.einsum("kij,kia->kja", plan, x))
                (g_wd,) = pullback(rkhs_smooth(y, force) / y.shape[0])
                g_sur = jax.grad(surrogate)(params, batch)
                grads = jax.tree_util.tree_map(lambda s_, w_: -(s_ - beta * w_), g_sur, g_wd)
                updates, opt_state = self._pi_opt.update(grads, opt_state, params)
                return (optax.apply_updates(params, updates), opt_state), jnp.mean(wd)

            (params, opt_state), _ = jax.lax.scan(step, (params, opt_state), None, length=steps)
            return params, opt_state

        def adam_update(params, opt_state, batch):
            def step(carry, _):
                params, opt_state = carry
                grads = jax.grad(lambda t: -surrogate(t, batch))(params)
                updates, opt_state = self._pi_opt.update(grads, opt_state, params)
                return (optax.apply_updates(params, updates), opt_state), None

            (params, opt_state), _ = jax.lax.scan(step, (params, opt_state), None, length=steps)
            return params, opt_state

        self._wd_update = self._jit("wd_update", wd_update)
        self._penalised_update = self._jit("penalised_update", penalised_update)
        self._exact_wd = self._jit("exact_wd", exact_wd)
        self._w2 = self._jit("w2", w2_of)
        self._adam_update = self._jit("adam_update", adam_update)
        self._particle_update = self._jit("particle_update", particle_update)
        self._particle_wd = self._jit("particle_wd", particle_wd)

    def update_policy(self, old: dict, batch: dict) -> tuple[dict, dict]:
        cfg = self.cfg
        if cfg.trust_region == "kl":
            flat, k = self._natural_step(ravel_pytree(old)[0], old["log_std"], batch)
            return self._unravel(flat), {"line_search_step": int(k)}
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
        states = jnp.asarray(states)
        beta = self.penalty.beta
        args = (old, self.pi_state, batch, eps, states, jnp.float32(beta))
        if cfg.trust_region == "wd_particles":
            params, self.pi_state = self._particle_update(*args)

            def wd_at(theta):
                return float(self._particle_wd(theta, batch, eps, states))
        elif cfg.trust_region == "w2_gaussian":
            params, self.pi_state, _, _ = self._penalised_update(*args)

            def wd_at(theta):
                return float(self._w2(theta, batch, states))
        elif cfg.wd_dual == "log_partition":
            params, self.pi_state, duals, f_xx = self._penalised_update(*args)

            def wd_at(theta):
                return float(self._exact_wd(theta, batch, eps, states, duals, f_xx)[0])
        else:  # B.1's estimator for the gradient; its values are the exact ones of the samples
            params, self.pi_state, _ = self._wd_update(*args)
            zeros = jnp.zeros((k, cfg.wd_action_samples), jnp.float32)

            def wd_at(theta):
                return float(self._exact_wd(theta, batch, eps, states, (zeros, zeros), zeros)[0])

        info = {"beta": beta}
        if cfg.max_wd > 0:
            params, info["line_search_step"] = self._wd_line_search(old, params, batch, wd_at)
        info["wd"] = wd_at(params)  # the estimate at the policy the update ended at
        if cfg.beta_target > 0:
            measured = info["wd"]
            if cfg.beta_target_on == "kl":
                measured = float(self._mean_kl(params, old["log_std"], batch))
            self.penalty.update(measured)
        return params, info

    # -- checkpoint state: the adaptive β --------------------------------------------------
    def extra_state(self) -> dict:
        return {"beta": float(self.penalty.beta)}

    def load_extra_state(self, state: dict) -> None:
        self.penalty.beta = float(state.get("beta", self.cfg.beta))

    def _wd_line_search(self, old: dict, new: dict, batch: dict, wd_at) -> tuple[dict, int]:
        """Halve θ_new − θ_old until the surrogate improves on θ_old and D(π_old, π_θ) −
        D(π_old, π_old) ≤ ``max_wd``; θ_old if no halving passes (step −1). D is the exact
        WD_γ of the samples (or S_γ, or W2²) whatever estimator the update's gradient used
        (for ``wd_particles`` its Sinkhorn value), so one ``max_wd`` is one budget for AO
        and the particles (Fig. 9). With ``wd_debias`` the floor is S_γ(π_old, π_old) = 0 up to
        the estimator's rounding."""
        cfg = self.cfg
        flat0, _ = ravel_pytree(old)
        delta = ravel_pytree(new)[0] - flat0
        base, floor = float(self._flat_surrogate(flat0, batch)), wd_at(old)
        for k in range(cfg.line_search_steps):
            candidate = self._unravel(flat0 + (0.5**k) * delta)
            if (
                float(self._surrogate(candidate, batch)) > base
                and wd_at(candidate) - floor <= cfg.max_wd
            ):
                return candidate, k
        return old, -1


def rkhs_smooth(y: jnp.ndarray, force: jnp.ndarray) -> jnp.ndarray:
    """Kernel-average each state's per-particle gradients (S, M, a) with the RBF kernel
    exp(−‖y_j − y_k‖²/h²), h = the mean distance between that state's particles."""
    d2 = jnp.sum((y[:, :, None, :] - y[:, None, :, :]) ** 2, axis=-1)
    m = y.shape[1]
    h2 = (jnp.sum(jnp.sqrt(d2 + 1e-12), axis=(1, 2)) / (m * (m - 1))) ** 2 + 1e-12
    kernel = jnp.exp(-d2 / h2[:, None, None])
    return jnp.einsum("sjk,ska->sja", kernel, force) / jnp.sum(kernel, axis=2)[..., None]
