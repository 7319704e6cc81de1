"""Behaviour-guided policy gradients (App. B.1, Algorithms 5 and 6): an ask/tell learner.

BGPG maximises, by ``dual_steps`` (L) alternating steps per iteration,

    F(θ) = L(θ) + β · WD_γ(ν, μ_θ)

where L(θ) = E[A · π_θ(a|s) / π_old(a|s)] is the surrogate of :mod:`bges.pg.learner` (GAE
advantages of π_old = π_{t−1}, normalised), μ_θ the behaviour of the policy being optimised and ν
that of the previous ``num_prev`` policies π_{t−1}, …, π_{t−k} (the reference set, as in BGES; with
``num_prev = 1`` exactly Alg. 5/6's π_{t−1}). β < 0 keeps the new policy's behaviour close to
theirs (a trust region, Alg. 5's input); β > 0 pushes it away (exploration); β = 0 is plain
surrogate ascent (β moves with ``beta_schedule``: ``constant``, or ``linear`` to 0). Each
alternating step is an Adam ascent step (``dual_lr``) of the test
functions λ1, λ2 on the exp-form dual (Alg. 1; gradient Lemma C.2), then an Adam step
(``policy_lr``) of θ on −F. The estimator of WD_γ is the WD trust region's
(:mod:`bges.pg.trpo`, ``wd_dual``): by default the log-partition dual with λ1 on ν's points
solved by Sinkhorn (``sinkhorn_iters`` at θ_old, ``ao_steps`` iterations before each policy
step) and λ2 its soft c-transform — the exact WD_γ of the two point sets — optionally
debiased (``wd_debias``: S_γ, 0 at μ_θ = ν) and with the actions in π_old's standard
deviations (``wd_whiten``, off-policy); with ``wd_dual = "exp"``, B.1's test functions
λ1 = φᵀp1, λ2 = φᵀp2 on D = ``num_features`` random Fourier features of the RBF kernel
exp(−‖x − y‖²/σ²) (σ = ``wd_kernel_width``), p1, p2 from 0 every iteration, ``ao_steps``
Adam steps each. ``wd`` is the estimate at the policy the update ended at.

Embeddings (``bgpg_embedding``):

- ``"off_policy"`` (Alg. 6, the appendix's lower-variance estimator): the behaviour at a
  state s is the pair (s, a) with a = μ(s) + σ·ε, over K = ``wd_states`` states drawn from the
  batch (the state probing distribution: the states π_{t−1} visited, so it evolves with t;
  0 = every state). ν holds (s, a_k(s)) for each reference policy k at those states, μ_θ the
  pairs (s, μ_θ(s) + σ_θ·ε); the same ε for every policy (common random numbers: at θ = θ_k
  the two sets coincide). The WD term is differentiated through the reparameterised actions.
- ``"on_policy"`` (Alg. 5): the behaviour of a trajectory is ``embedding`` (any of the ES
  side's maps that reads observations, actions or rewards: ``states``, ``final_state``,
  ``reward_to_go``, ``actions``, or ``module:function``) of a piece of a stream's chunk
  between episode ends (the batch's trajectories; length ≤ steps per stream, padded as the
  ES embeddings pad). ν = the pieces of this batch (π_{t−1}) and of the previous num_prev − 1
  batches. μ_θ as Alg. 5 prints it, from fresh trajectories of π_θ (step a), with
  ``bgpg_fresh`` = F ≥ 1 (the default 1): the L inner steps run in F + 1 blocks; the first
  block's trajectories of π_θ are the batch (θ = θ_old there), and before each later block
  the workers roll out the policy the last block ended at (``steps_per_iteration`` steps more,
  from where the streams stand, counted in the timesteps: :meth:`tell` returns
  :data:`~bges.common.tasks.NEEDS_ROLLOUTS` and the next :meth:`ask` is that rollout's).
  Within a block μ_θ is the block's pieces weighted by their self-normalised importance
  weights w_j ∝ Π_t π_θ(a_t|s_t) / π_b(a_t|s_t) against the block's policy π_b, so the WD
  term's gradient flows through w (a score-function gradient,
  with a baseline); with F = 0 one block reweights the batch alone. Reweighting sees π_θ only
  on π_old's samples and misses most of a wider policy's behaviour (S_γ under a log-std step
  of +0.3 is a sixth of its value from fresh trajectories, ``tests/test_exact_dual.py``);
  fresh trajectories see it, at a finite-sample floor (S_γ > 0 at θ_old, so ``wd`` reads
  higher). Embeddings are standardised per iteration by the pooled mean and RMS radius of ν
  (which holds this batch's pieces once), so σ and γ are in those units.

Both embeddings share the duals of :mod:`bges.behavior.jax_dual` between weighted point sets
(:func:`~bges.behavior.jax_dual.semi_dual`, :func:`~bges.behavior.jax_dual.weighted_dual`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import jax
import jax.numpy as jnp
import numpy as np
import optax

from bges.behavior.embeddings import Trajectory, embed, get_embedding
from bges.behavior.jax_dual import (
    phi,
    semi_dual,
    sinkhorn_potential,
    sqeuclidean_cost,
    wd_features,
    weighted_dual,
)
from bges.common.records import IterationResult
from bges.common.schedules import make_beta_schedule
from bges.common.tasks import NEEDS_ROLLOUTS, NeedsRollouts
from bges.pg.learner import PGLearner, log_prob, mlp, normalized_obs, to_jax, to_numpy
from bges.pg.settings import BGPG_EMBEDDINGS
from bges.pg.streams import PGAsk, PGResults

# weighted_dual: re-exported (docs/api.md); it lives in bges.behavior.jax_dual
__all__ = ["BGPG", "BGPG_EMBEDDINGS", "segments", "weighted_dual"]


def segments(res: PGResults, horizon: int, embedding) -> tuple[np.ndarray, np.ndarray]:
    """The batch's trajectories: pieces of each stream's chunk between episode ends.

    Returns (embeddings (M, k) float64 of ``embedding`` with horizon ``horizon`` = steps per
    stream, piece id of every step of the batch (n,) int, in batch order).
    """
    embs, ids, start_id = [], [], 0
    for c in res.chunks:
        done = c.done
        ends = [*np.flatnonzero(done[:-1]), done.shape[0] - 1]
        start = 0
        for k, end in enumerate(ends):
            obs = np.concatenate([c.obs[start : end + 1], c.next_obs[end : end + 1]])
            traj = Trajectory(
                obs, c.actions[start : end + 1], c.rewards[start : end + 1],
                np.zeros((obs.shape[0], 2)),
            )  # fmt: skip
            embs.append(embed(embedding, traj, horizon))
            ids.append(np.full(end + 1 - start, start_id + k))
            start = end + 1
        start_id += len(ends)
    return np.asarray(embs, dtype=np.float64), np.concatenate(ids)


def _padded(z: np.ndarray, multiple: int = 32) -> tuple[jnp.ndarray, jnp.ndarray]:
    """``z`` (M, k) padded with zero rows to a multiple of ``multiple`` (so the compiled update
    sees few distinct shapes) and the mask of its real rows."""
    rows = -(-z.shape[0] // multiple) * multiple
    out = np.zeros((rows, z.shape[1]))
    out[: z.shape[0]] = z
    mask = np.arange(rows) < z.shape[0]
    return jnp.asarray(out, jnp.float32), jnp.asarray(mask)


@dataclass(frozen=True)
class _Reference:
    """ν of the on-policy term, standardised: this batch's pieces and the previous batches'
    (``x`` (rows, k) padded, ``x_mask``), by the pooled mean ``center`` (k,) and RMS radius
    ``scale`` of those pieces."""

    x: jnp.ndarray
    x_mask: jnp.ndarray
    center: np.ndarray
    scale: float

    def embedded(self, z: np.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
        """Pieces ``z`` (M, k) in ν's units, padded, and their mask."""
        return _padded((z - self.center) / self.scale)


@dataclass
class _FreshIteration:
    """An on-policy iteration with fresh rollouts in flight (``bgpg_fresh``): the batch's
    ask, results and update batch, θ_old, where the update stands and what remains."""

    ask: PGAsk
    res: PGResults
    batch: dict
    old: dict
    params: dict
    ref: _Reference
    beta: float
    blocks: list[int]  # policy steps of the blocks still to run
    timesteps: int
    wd: float = float("nan")


class BGPG(PGLearner):
    """The learner of ``algo = "bgpg"``; ``cfg`` is a validated Config."""

    def __init__(self, cfg, obs_dim: int, act_dim: int):
        super().__init__(cfg, obs_dim, act_dim)
        self.on_policy = cfg.bgpg_embedding == "on_policy"
        if self.on_policy:
            self.embedding = get_embedding(cfg.embedding)
            self.piece_horizon = cfg.steps_per_iteration // cfg.num_streams
            dummy = Trajectory(np.zeros((2, obs_dim)), np.zeros((1, act_dim)), np.zeros(1),
                               np.zeros((2, 2)))  # fmt: skip
            dim = embed(self.embedding, dummy, self.piece_horizon).shape[0]
        else:
            dim = obs_dim + act_dim
        self.wd_w, self.wd_b = wd_features(
            np.random.default_rng([cfg.seed, 0xB6B6]), dim, cfg.num_features, cfg.wd_kernel_width
        )
        # the reference set besides π_{t−1}: previous policies (off-policy) or previous
        # batches' trajectory embeddings (on-policy), newest first
        self.previous: list = []
        self._fresh: _FreshIteration | None = None  # an iteration waiting for fresh rollouts
        self._dual_opt = optax.adam(cfg.dual_lr)
        self.schedule = make_beta_schedule(cfg)  # `constant` or `linear` (β → 0)
        self._compile_bgpg()

    # -- the batch: the on-policy embeddings ---------------------------------------------
    def batch(self, ask: PGAsk, res: PGResults):
        batch, targets = super().batch(ask, res)
        if self.on_policy:
            embs, ids = segments(res, self.piece_horizon, self.embedding)
            self._pieces = embs
            batch = {**batch, "piece": jnp.asarray(ids)}
        return batch, targets

    def _reference(self) -> _Reference:
        refs = [self._pieces, *self.previous]
        pooled = np.concatenate(refs)  # μ ∪ ν: this batch's pieces once
        center = pooled.mean(0)
        scale = float(np.sqrt(np.mean(np.sum((pooled - center) ** 2, axis=1)))) or 1.0
        x, x_mask = _padded((pooled - center) / scale)
        return _Reference(x, x_mask, center, scale)

    # -- fresh rollouts of π_θ within the iteration (Alg. 5 step a) ------------------------
    def ask(self) -> PGAsk:
        """The iteration's ask; while fresh rollouts are due, one of π_θ as the update left
        it, from where the streams stand, with the iteration's observation normalisation and
        no eval episodes."""
        fresh = self._fresh
        if fresh is None:
            return super().ask()
        more = self.member_ask(to_numpy(fresh.params), self.streams, self.cfg.seed,
                               evaluate=False)  # fmt: skip
        return replace(more, obs_mean=fresh.ask.obs_mean, obs_std=fresh.ask.obs_std)

    def tell(self, ask: PGAsk, res: PGResults) -> IterationResult | NeedsRollouts:
        if not (self.on_policy and self.cfg.bgpg_fresh):
            return super().tell(ask, res)
        self.check_iteration(ask)
        fresh = self._fresh
        if fresh is None:  # the batch of π_{t−1}: the first block's trajectories of π_θ
            batch, _ = self.batch(ask, res)
            old = to_jax(self.policy)
            blocks = [len(b) for b in np.array_split(np.arange(self.cfg.dual_steps),
                                                     self.cfg.bgpg_fresh + 1)]  # fmt: skip
            fresh = self._fresh = _FreshIteration(
                ask, res, batch, old, old, self._reference(),
                self.schedule.step(self.iteration, None), blocks, res.timesteps,
            )  # fmt: skip
            pieces, embs = batch, self._pieces
        else:  # fresh trajectories of the policy the last block ended at
            fresh.timesteps += res.timesteps
            pieces, embs = self._fresh_pieces(ask, res, fresh.params)
        y, y_mask = fresh.ref.embedded(embs)
        duals = jnp.zeros((2, self.cfg.num_features), jnp.float32)
        update = self._on_policy_update(fresh.blocks.pop(0))
        fresh.params, self.pi_state, _, wd = update(
            fresh.params, self.pi_state, duals, fresh.batch, pieces, jnp.float32(fresh.beta),
            fresh.ref.x, y, fresh.ref.x_mask, y_mask,
        )  # fmt: skip
        fresh.wd = float(wd)
        if fresh.blocks:
            self.streams = self.absorb(res)
            return NEEDS_ROLLOUTS
        self._fresh = None
        self.previous = [self._pieces, *self.previous][: self.cfg.num_prev - 1]
        info = {"wd": fresh.wd, "beta": fresh.beta}
        return self.finish(fresh.res, fresh.batch, fresh.old, fresh.params, info,
                           fresh.timesteps, latest=res)  # fmt: skip

    def _fresh_pieces(self, ask: PGAsk, res: PGResults, params: dict) -> tuple[dict, np.ndarray]:
        """The fresh rollouts' steps as :meth:`piece_weights` reads them (observations
        normalised as the iteration's, the log-probabilities of ``params`` that rolled them
        out) and their pieces' embeddings (M, k)."""
        obs = normalized_obs(ask, np.concatenate([c.obs for c in res.chunks]))
        embs, ids = segments(res, self.piece_horizon, self.embedding)
        pieces = {
            "obs": jnp.asarray(obs, jnp.float32),
            "act": jnp.asarray(np.concatenate([c.actions for c in res.chunks]), jnp.float32),
            "piece": jnp.asarray(ids),
        }
        pieces["logp_old"], _ = self._old_policy(params, pieces["obs"], pieces["act"])
        return pieces, embs

    # -- the update ------------------------------------------------------------------------
    def _compile_bgpg(self) -> None:
        cfg = self.cfg
        w, b = jnp.asarray(self.wd_w, jnp.float32), jnp.asarray(self.wd_b, jnp.float32)
        gamma, steps = cfg.gamma, cfg.dual_steps
        surrogate = self.surrogate_fn

        exp_form = cfg.wd_dual == "exp"

        def alternate(params, opt_state, duals, batch, beta, problem, steps=steps):
            """``steps`` (L) alternating steps: the test functions up on the dual, then θ on −F.

            ``problem(θ) → (x, y, wx, wy)`` is the two weighted point sets at θ. With the exp
            form the duals are B.1's feature coefficients (p1, p2), ``ao_steps`` Adam steps
            each; with the log-partition form λ1 on x (and on y for the debiased self term),
            ``ao_steps`` Sinkhorn iterations each, warm-started from ``sinkhorn_iters`` at θ."""

            def wd_of(theta, d):
                x, y, wx, wy = problem(theta)
                if exp_form:
                    return weighted_dual(d[0], d[1], phi(x, w, b), phi(y, w, b), x, y, wx, wy,
                                         gamma)  # fmt: skip
                return divergence(d, x, y, wx, wy)

            def improve(theta, d, dual_state, iters):
                if exp_form:
                    for _ in range(iters):
                        grads = jax.grad(lambda d_: -wd_of(theta, d_))(d)
                        updates, dual_state = self._dual_opt.update(grads, dual_state, d)
                        d = optax.apply_updates(d, updates)
                    return d, dual_state
                return refine(d, *problem(theta), iters), dual_state

            def step(carry, _):
                params, opt_state, duals, dual_state = carry
                duals, dual_state = improve(params, duals, dual_state, cfg.ao_steps)

                def loss(theta):
                    return -(surrogate(theta, batch) + beta * wd_of(theta, duals))

                grads = jax.grad(loss)(params)
                updates, opt_state = self._pi_opt.update(grads, opt_state, params)
                return (optax.apply_updates(params, updates), opt_state, duals, dual_state), None

            if not exp_form:  # λ1 of each term solved at θ_old first
                x, y, _, _ = problem(params)
                duals = (jnp.zeros(x.shape[0]), jnp.zeros(x.shape[0]), jnp.zeros(y.shape[0]))
                duals, _ = improve(params, duals, None, cfg.sinkhorn_iters)
            init = (params, opt_state, duals, self._dual_opt.init(duals))
            (params, opt_state, duals, _), _ = jax.lax.scan(step, init, None, length=steps)
            # the estimate at the policy the update ended at
            final, _ = improve(params, duals, None, 0 if exp_form else cfg.sinkhorn_iters)
            return params, opt_state, duals, wd_of(params, final)

        def solve(f, a, c, wa, wc, iters):
            return sinkhorn_potential(f, sqeuclidean_cost(a, c), jnp.log(wa), jnp.log(wc),
                                      gamma, iters)  # fmt: skip

        def value(f, a, c, wa, wc):
            return semi_dual(f, sqeuclidean_cost(a, c), jnp.log(wa), wa, wc, gamma)

        def refine(d, x, y, wx, wy, iters):
            """λ1 of WD_γ(ν, μ_θ), and of the self terms when debiased (on x and y)."""
            f_xy, f_xx, f_yy = d
            f_xy = solve(f_xy, x, y, wx, wy, iters)
            if cfg.wd_debias:
                f_xx, f_yy = solve(f_xx, x, x, wx, wx, iters), solve(f_yy, y, y, wy, wy, iters)
            return f_xy, f_xx, f_yy

        def divergence(d, x, y, wx, wy):
            """WD_γ(ν, μ_θ), or S_γ when debiased (the log-partition dual at λ1's)."""
            f_xy, f_xx, f_yy = d
            out = value(f_xy, x, y, wx, wy)
            if cfg.wd_debias:
                out = out - 0.5 * value(f_xx, x, x, wx, wx) - 0.5 * value(f_yy, y, y, wy, wy)
            return out

        def pairs(theta, obs_k, eps, scale):
            """(s, a) with a = μ_θ(s) + σ_θ·ε, the action in cost units: (K, obs + act)."""
            act = mlp(theta, obs_k) + jnp.exp(theta["log_std"]) * eps
            return jnp.concatenate([obs_k, act / scale], 1)

        def off_policy_problem(theta, obs_k, eps, refs):
            """ν = {(s, a_k(s))} of the reference policies, μ_θ, uniform weights."""
            scale = jnp.exp(refs[0]["log_std"]) if cfg.wd_whiten else 1.0
            x = jnp.concatenate([pairs(r, obs_k, eps, scale) for r in refs])
            y = pairs(theta, obs_k, eps, scale)
            return (
                x,
                y,
                jnp.full(x.shape[0], 1.0 / x.shape[0]),
                jnp.full(y.shape[0], 1.0 / y.shape[0]),
            )

        def off_policy_wd(theta, duals, obs_k, eps, refs):
            """WD_γ between ν and μ_θ at given duals (B.1's exp form, feature coefficients)."""
            x, y, wx, wy = off_policy_problem(theta, obs_k, eps, refs)
            return weighted_dual(duals[0], duals[1], phi(x, w, b), phi(y, w, b), x, y, wx, wy,
                                 gamma)  # fmt: skip

        def off_policy_update(params, opt_state, duals, batch, beta, states, eps, refs):
            obs_k = batch["obs"][states]
            return alternate(
                params, opt_state, duals, batch, beta,
                lambda t: off_policy_problem(t, obs_k, eps, refs),
            )  # fmt: skip

        def piece_weights(theta, pieces, y_mask):
            """Self-normalised importance weights of the pieces under π_θ (M,) against the
            policy that rolled them out (``pieces``: ``obs``, ``act``, its ``logp_old``,
            ``piece`` id of every step); padding pieces (``y_mask`` False) get weight 0."""
            log_ratio = log_prob(theta, pieces["obs"], pieces["act"]) - pieces["logp_old"]
            per_piece = jax.ops.segment_sum(log_ratio, pieces["piece"],
                                            num_segments=y_mask.shape[0])  # fmt: skip
            return jax.nn.softmax(jnp.where(y_mask, per_piece, -jnp.inf))

        def on_policy_update(n_steps):
            """The update of ``n_steps`` policy steps: the surrogate on ``batch``, μ_θ the
            ``pieces`` (embedded as ``y``) reweighted to π_θ."""

            def update(params, opt_state, duals, batch, pieces, beta, x, y, x_mask, y_mask):
                wx = x_mask / jnp.sum(x_mask)
                tiny = 1e-30  # padding rows: weight ≈ 0 but a finite log for the Sinkhorn steps

                def problem(theta):
                    wy = piece_weights(theta, pieces, y_mask)
                    return x, y, jnp.maximum(wx, tiny), jnp.maximum(wy, tiny)

                return alternate(params, opt_state, duals, batch, beta, problem, n_steps)

            return self._jit(f"on_policy_update_{n_steps}", update)

        self._off_policy_update = self._jit("off_policy_update", off_policy_update)
        self._on_policy_update = on_policy_update
        self.off_policy_wd, self.piece_weights = off_policy_wd, piece_weights

    def update_policy(self, old: dict, batch: dict) -> tuple[dict, dict]:
        cfg = self.cfg
        # (p1, p2) from 0 (exp form); the log-partition form solves its own at θ_old
        duals = jnp.zeros((2, cfg.num_features), jnp.float32)
        beta_t = self.schedule.step(self.iteration, None)
        beta = jnp.float32(beta_t)
        if self.on_policy:
            ref = self._reference()
            y, y_mask = ref.embedded(self._pieces)
            params, self.pi_state, _, wd = self._on_policy_update(cfg.dual_steps)(
                old, self.pi_state, duals, batch, batch, beta, ref.x, y, ref.x_mask, y_mask
            )
            self.previous = [self._pieces, *self.previous][: cfg.num_prev - 1]
        else:
            n = batch["obs"].shape[0]
            k = n if cfg.wd_states in (0, n) else min(cfg.wd_states, n)
            states = np.arange(n) if k == n else np.sort(self.rng.choice(n, size=k, replace=False))
            eps = jnp.asarray(self.rng.standard_normal((k, batch["act"].shape[1])), jnp.float32)
            refs = [old, *[{n_: jnp.asarray(v, jnp.float32) for n_, v in p.items()}
                           for p in self.previous]]  # fmt: skip
            params, self.pi_state, _, wd = self._off_policy_update(
                old, self.pi_state, duals, batch, beta, jnp.asarray(states), eps, refs
            )
            snapshot = {n_: np.asarray(v, np.float64) for n_, v in old.items()}
            self.previous = [snapshot, *self.previous][: cfg.num_prev - 1]
        return params, {"wd": float(wd), "beta": beta_t}

    # -- checkpoint state --------------------------------------------------------------------
    def extra_state(self) -> dict:
        return {"previous": list(self.previous)}

    def load_extra_state(self, state: dict) -> None:
        if self.on_policy:
            self.previous = [np.asarray(p, np.float64) for p in state["previous"]]
        else:
            self.previous = [
                {k: np.asarray(v, np.float64) for k, v in p.items()} for p in state["previous"]
            ]
