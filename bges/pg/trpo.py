"""TRPO with no, KL and Wasserstein trust regions (App. B.1, Fig. 8, Fig. 9): an ask/tell
learner.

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

The trust region (``trust_region``) is an object of :mod:`bges.pg.trust_regions`, and the
update is one of two paths, each written once here:

- a *constrained* region (``kl``, ``w2_natural``, ``wd_natural``): the natural step — the
  direction H⁻¹g by ``cg_iters`` conjugate-gradient steps on the region's Hessian-vector
  products at θ_old (plus ``cg_damping``), scaled to ½ sᵀHs = bound (``max_kl`` for the KL,
  ``wd_step`` for the Wasserstein ones), and a backtracking line search of
  ``line_search_steps`` halvings that rejects a step whose divergence exceeds 1.5 · bound or
  that does not improve the surrogate (then θ stays). ``kl`` is TRPO as in the reference
  implementation the appendix used;
- a *penalty* region (``wd``, ``w2_gaussian``, ``kl_penalty``, ``wd_particles``, ``none``):
  the appendix's dual form, maximise L(θ) − β·D(π_old, π_θ) by T = ``policy_steps`` Adam
  steps of θ (``policy_lr``; the Adam state carried across iterations or fresh at every
  update, ``policy_opt_carry``), the region's estimator refined before each step. With
  ``max_wd`` > 0 the update is then halved until D(π_old, π_new) − D(π_old, π_old) ≤
  ``max_wd`` and the surrogate improves (the appendix's line search, a safety net). With
  ``beta_target`` > 0, β adapts after every update as PPO's KL penalty does (×2 if the
  update's divergence exceeds 1.5 · target, ÷2 below target / 1.5;
  :class:`~bges.common.schedules.TargetBeta`), reading D of the penalised update *before*
  the line search (``beta_measure = "update"``; ``"line_searched"`` reads it after, as 0.3
  did — a rule the cap can clip so that β only falls) or its KL (``beta_target_on``).

The sampled regions compare the policies on ``wd_states`` = K states drawn from the batch
each iteration (0: all), embedding each state's behaviour by ``wd_action_samples`` actions
with noise ε drawn once per iteration and shared by π_old and π_θ.

Metrics (:class:`bges.common.records.IterationResult`): ``kl`` (mean KL(π_old ‖ π_new) over the
batch), ``wd`` (the Wasserstein regions' D(π_old, π_new) at the policy the update ended at),
``update_divergence`` (a penalty region's D of the penalised update before the line search:
what β's rule reads), ``beta`` (the β of the update), ``line_search_step``, ``policy_loss``
(−L at the new θ), ``value_loss`` (mean squared error of the value network after its fit),
``entropy`` (of the new policy, per state), ``reward_mean`` (mean return of the episodes that
ended in the batch), ``eval_return`` (the mean-action policy's return, every ``eval_every``
iterations).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.flatten_util import ravel_pytree

from bges.behavior.jax_dual import dual_per_state, sinkhorn, wd_features
from bges.common.schedules import TargetBeta
from bges.pg.learner import PGLearner, to_jax
from bges.pg.trust_regions import TRUST_REGIONS, Sample, make_region, rkhs_smooth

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
        features = wd_features(
            np.random.default_rng([cfg.seed, 0xD0A1]), act_dim, cfg.num_features,
            cfg.wd_kernel_width,
        )  # fmt: skip
        self.region = make_region(cfg, self.mean_kl_fn, features)
        self.penalty = TargetBeta(cfg.beta, cfg.beta_target)  # β, adapted if beta_target > 0
        self._compile()

    def _compile(self) -> None:
        cfg, region, surrogate = self.cfg, self.region, self.surrogate_fn
        _, unravel = ravel_pytree(to_jax(self.policy))  # the natural step's flat vectors
        self._unravel = unravel

        def flat_surrogate(flat, batch):
            return surrogate(unravel(flat), batch)

        def natural_step(flat0, s):
            """The natural step, compiled whole: H⁻¹g by CG on the region's HVPs at θ_old
            (plus damping), scaled to ½ sᵀHs = bound, then every halving of the line search
            at once; the first that keeps D within 1.5 · bound and improves the surrogate
            wins. Returns (θ (flat), its halving k or −1 and θ_old when none passes, D there)."""
            aux = region.prepare(unravel(flat0), s)
            g = jax.grad(flat_surrogate)(flat0, s.batch)
            hessian_vector = region.hvp(unravel, flat0, s, aux)

            def fisher_vector(v):
                return hessian_vector(v) + cfg.cg_damping * v

            step, _ = jax.scipy.sparse.linalg.cg(
                fisher_vector, g, tol=0.0, atol=_CG_RESIDUAL, maxiter=cfg.cg_iters
            )
            shs = 0.5 * step @ fisher_vector(step)
            full = step * jnp.sqrt(region.bound / jnp.where(shs > 0, shs, 1.0))
            halvings = 0.5 ** jnp.arange(cfg.line_search_steps, dtype=flat0.dtype)
            candidates = flat0 + halvings[:, None] * full
            divergences = jax.vmap(lambda c: region.divergence(unravel(c), s, aux))(candidates)
            gains = jax.vmap(flat_surrogate, (0, None))(candidates, s.batch)
            passes = (divergences <= 1.5 * region.bound) & (gains > flat_surrogate(flat0, s.batch))
            passes = passes & (shs > 0)  # a NaN or non-positive curvature: no step
            k = jnp.argmax(passes)
            found = jnp.any(passes)
            return (
                jnp.where(found, candidates[k], flat0),
                jnp.where(found, k, -1),
                jnp.where(found, divergences[k], 0.0),
            )

        def penalised_update(params, opt_state, s, beta):
            """``policy_steps`` Adam steps of θ on −(L − β·D), the region's estimator refined
            before each. Returns θ, the optimiser state and the estimator's state."""

            def step(carry, _):
                params, opt_state, state = carry
                state = region.refine(state, params, s)

                def loss(theta):
                    return -(surrogate(theta, s.batch) - beta * region.penalty(theta, s, state))

                grads = jax.grad(loss)(params)
                updates, opt_state = self._pi_opt.update(grads, opt_state, params)
                return (optax.apply_updates(params, updates), opt_state, state), None

            init = (params, opt_state, region.start(params, s))
            (params, opt_state, state), _ = jax.lax.scan(step, init, None, length=cfg.policy_steps)
            return params, opt_state, state

        self._flat_surrogate = self._jit("flat_surrogate", flat_surrogate)
        if region.kind == "constrained":
            self._natural_step = self._jit("natural_step", natural_step)
        else:
            self._penalised_update = self._jit("penalised_update", penalised_update)
            self._estimate = self._jit("estimate", region.estimate)

    def _sample(self, batch: dict) -> Sample:
        """The update's :class:`Sample`: K of the n states and the embedding's ε (K, M, a),
        drawn from the learner's stream when the region compares sampled actions."""
        cfg = self.cfg
        n = batch["obs"].shape[0]
        if not self.region.samples:
            return Sample(batch, jnp.arange(n), jnp.zeros((0,), jnp.float32))
        k = n if cfg.wd_states in (0, n) else min(cfg.wd_states, n)
        states = np.arange(n) if k == n else np.sort(self.rng.choice(n, size=k, replace=False))
        shape = (k, cfg.wd_action_samples, batch["act"].shape[1])
        eps = jnp.asarray(self.rng.standard_normal(shape), jnp.float32)
        return Sample(batch, jnp.asarray(states), eps)

    def update_policy(self, old: dict, batch: dict) -> tuple[dict, dict]:
        s = self._sample({**batch, "log_std_old": old["log_std"]})
        if self.region.kind == "constrained":
            return self._constrained_update(old, s)
        return self._penalised(old, s)

    def _constrained_update(self, old: dict, s: Sample) -> tuple[dict, dict]:
        flat, k, d = self._natural_step(ravel_pytree(old)[0], s)
        info = {"line_search_step": int(k)}
        if self.cfg.trust_region != "kl":
            info["wd"] = float(d)
        return self._unravel(flat), info

    def _penalised(self, old: dict, s: Sample) -> tuple[dict, dict]:
        cfg, region = self.cfg, self.region
        beta = self.penalty.beta if region.measures else 0.0
        opt_state = self.pi_state if cfg.policy_opt_carry else self._pi_opt.init(old)
        params, self.pi_state, state = self._penalised_update(old, opt_state, s, jnp.float32(beta))
        if not region.measures:
            return params, {}

        def divergence_at(theta):
            return float(self._estimate(theta, s, state))

        update = params  # the penalised update, before the line search
        info = {"beta": beta, "update_divergence": divergence_at(update)}
        if cfg.max_wd > 0:
            params, info["line_search_step"], info["wd"] = self._line_search(
                old, update, s, divergence_at
            )
        else:
            info["wd"] = info["update_divergence"]
        if cfg.trust_region == "kl_penalty":
            info.pop("wd")  # its D is the KL, reported as ``kl``
        if cfg.beta_target > 0:
            read = update if cfg.beta_measure == "update" else params
            if cfg.beta_target_on == "kl" or cfg.trust_region == "kl_penalty":
                measured = float(self._mean_kl(read, old["log_std"], s.batch))
            else:
                measured = info["update_divergence"] if read is update else info["wd"]
            self.penalty.update(measured)
        return params, info

    # -- checkpoint state: the adaptive β --------------------------------------------------
    def extra_state(self) -> dict:
        return {"beta": float(self.penalty.beta)}

    def load_extra_state(self, state: dict) -> None:
        self.penalty.beta = float(state.get("beta", self.cfg.beta))

    def _line_search(
        self, old: dict, new: dict, s: Sample, divergence_at
    ) -> tuple[dict, int, float]:
        """Halve θ_new − θ_old until the surrogate improves on θ_old and D(π_old, π_θ) −
        D(π_old, π_old) ≤ ``max_wd``; θ_old if no halving passes (step −1). Returns θ, the
        step and D there. D is the
        region's estimate (the exact WD_γ of the samples, S_γ, W2², the KL, or for
        ``wd_particles`` its Sinkhorn value) whatever its gradient used, so one ``max_wd`` is
        one budget for AO and the particles (Fig. 9). With ``wd_debias`` the floor is
        S_γ(π_old, π_old) = 0 up to the estimator's rounding."""
        cfg = self.cfg
        flat0, _ = ravel_pytree(old)
        delta = ravel_pytree(new)[0] - flat0
        base, floor = float(self._flat_surrogate(flat0, s.batch)), divergence_at(old)
        for k in range(cfg.line_search_steps):
            candidate = self._unravel(flat0 + (0.5**k) * delta)
            if float(self._surrogate(candidate, s.batch)) > base:
                d = divergence_at(candidate)
                if d - floor <= cfg.max_wd:
                    return candidate, k, d
        return old, -1, floor
