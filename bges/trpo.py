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

from bges.gaussian import init_params
from bges.policies import RunningStat
from bges.records import IterationResult
from bges.streams import PGAsk, PGResults, StreamState
from bges.trust_regions import TRUST_REGIONS

__all__ = ["PGAsk", "PGResults", "TRPO", "TRUST_REGIONS", "dual_per_state", "wd_features"]


_LOG_2PI = math.log(2.0 * math.pi)
_EXP_CAP = 50.0  # the exp-form dual's exponent is capped here (e^50 ≈ 5e21): no overflow


# -- networks (JAX) -------------------------------------------------------------------------


def _mlp(params: dict, x: jnp.ndarray) -> jnp.ndarray:
    last = sum(1 for k in params if k.startswith("w")) - 1
    h = x
    for k in range(last):
        h = jnp.tanh(h @ params[f"w{k}"] + params[f"b{k}"])
    return h @ params[f"w{last}"] + params[f"b{last}"]


def _log_prob(params: dict, obs: jnp.ndarray, act: jnp.ndarray) -> jnp.ndarray:
    log_std = params["log_std"]
    z = (act - _mlp(params, obs)) * jnp.exp(-log_std)
    return -0.5 * jnp.sum(z * z + 2.0 * log_std + _LOG_2PI, axis=-1)


def _kl(old_mean, old_log_std, new_mean, new_log_std) -> jnp.ndarray:
    """KL(N_old ‖ N_new) per row, diagonal Gaussians."""
    var_old, var_new = jnp.exp(2 * old_log_std), jnp.exp(2 * new_log_std)
    return jnp.sum(
        new_log_std - old_log_std + (var_old + (old_mean - new_mean) ** 2) / (2 * var_new) - 0.5,
        axis=-1,
    )


def _value(vparams: dict, obs: jnp.ndarray) -> jnp.ndarray:
    return _mlp(vparams, obs)[..., 0]


# -- the Wasserstein trust region (per-state duals, Eq. 12 / Lemma C.2) -----------------------


def wd_features(
    rng: np.random.Generator, act_dim: int, num_features: int, width: float
) -> tuple[np.ndarray, np.ndarray]:
    """(W (a, D), b (D,)) of φ(a) = sqrt(2/D) cos(aW + b) ≈ the kernel exp(−‖x − y‖²/σ²):
    frequencies N(0, 2/σ²) (not N(0, 1/σ²), which would be exp(−‖x − y‖²/2σ²))."""
    w = rng.standard_normal((act_dim, num_features)) * (math.sqrt(2.0) / width)
    b = rng.uniform(0.0, 2.0 * math.pi, size=num_features)
    return w, b


def _phi(z: jnp.ndarray, w: jnp.ndarray, b: jnp.ndarray) -> jnp.ndarray:
    return jnp.sqrt(2.0 / w.shape[1]) * jnp.cos(z @ w + b)


def dual_per_state(
    p1: jnp.ndarray,
    p2: jnp.ndarray,
    x: jnp.ndarray,
    y: jnp.ndarray,
    w: jnp.ndarray,
    b: jnp.ndarray,
    gamma: float,
) -> jnp.ndarray:
    """The exp-form dual of WD_γ at every state (Eq. 12 with β = 1), shape (S,).

    ``x`` (S, M, a) samples of μ_s (the old policy), ``y`` (S, M, a) of ν_s (π_θ); λ1 = φ p1,
    λ2 = φ p2 with p1, p2 (S, D). Each value is a lower bound on that state's WD_γ.
    """
    return _dual(p1, p2, _phi(x, w, b), x, y, w, b, gamma)


def _dual(p1, p2, phi_x, x, y, w, b, gamma) -> jnp.ndarray:
    """:func:`dual_per_state` with the features of the fixed samples x given."""
    l1 = jnp.einsum("smd,sd->sm", phi_x, p1)
    l2 = jnp.einsum("smd,sd->sm", _phi(y, w, b), p2)
    cost = jnp.sum((x[:, :, None, :] - y[:, None, :, :]) ** 2, axis=-1)  # (S, M, M)
    expo = jnp.minimum((l1[:, :, None] - l2[:, None, :] - cost) / gamma, _EXP_CAP)
    return l1.mean(1) - l2.mean(1) - gamma * jnp.exp(expo).mean((1, 2)) + gamma


# -- the learner ----------------------------------------------------------------------------


def _to_jax(tree: dict) -> dict:
    return {k: jnp.asarray(v, dtype=jnp.float32) for k, v in tree.items()}


def _to_numpy(tree: dict) -> dict:
    return {k: np.asarray(v, dtype=np.float64) for k, v in tree.items()}


def _gae(chunk: dict, values, next_values, discount: float, lam: float) -> np.ndarray:
    """GAE advantages of one stream's contiguous chunk (T,); the chunk's last step and every
    truncated step bootstrap with V(s')."""
    rewards, term = chunk["rewards"], chunk["terminated"]
    done = term | chunk["truncated"]
    delta = rewards + discount * next_values * (~term) - values
    adv = np.zeros_like(delta)
    running = 0.0
    for t in range(delta.shape[0] - 1, -1, -1):
        running = delta[t] + discount * lam * running * (0.0 if done[t] else 1.0)
        adv[t] = running
    return adv


class TRPO:
    """The policy-gradient learner of ``algo = "trpo"``; ``cfg`` is a validated Config.

    Args:
        cfg: run config (``trust_region``, ``steps_per_iteration``, ``num_streams``, …).
        obs_dim, act_dim: the env's observation and action sizes.
    """

    def __init__(self, cfg, obs_dim: int, act_dim: int):
        self.cfg = cfg
        init = np.random.default_rng([cfg.seed, 0x7E7A])
        self.policy = init_params(init, obs_dim, act_dim, cfg.hidden_sizes, out_scale=0.01)
        value = init_params(init, obs_dim, 1, cfg.hidden_sizes, out_scale=1.0)
        value.pop("log_std")
        self.value = value
        self.wd_w, self.wd_b = wd_features(
            np.random.default_rng([cfg.seed, 0xD0A1]),
            act_dim,
            cfg.num_features,
            cfg.wd_kernel_width,
        )
        self._vf_opt = optax.adam(cfg.vf_lr)
        self._pi_opt = optax.adam(cfg.policy_lr)
        self._dual_opt = optax.adam(cfg.dual_lr)
        self.vf_state = self._vf_opt.init(_to_jax(self.value))
        self.pi_state = self._pi_opt.init(_to_jax(self.policy))
        self.obs_stat = RunningStat.zeros(obs_dim)
        self.streams: list[dict | None] = [None] * cfg.num_streams
        self.rng = np.random.default_rng(cfg.seed)
        self.iteration = 0
        self.timesteps_total = 0
        self._compile()

    # -- ask ---------------------------------------------------------------------------------
    def normalization(self) -> tuple[np.ndarray, np.ndarray]:
        return self.obs_stat.normalization(self.cfg.obs_norm)

    def ask(self) -> PGAsk:
        cfg = self.cfg
        seeds = self.rng.integers(0, 2**31 - 1, size=cfg.num_streams + cfg.eval_episodes)
        evaluate = (
            self.iteration + 1
        ) % cfg.eval_every == 0 or self.iteration + 1 == cfg.iterations
        mean, std = self.normalization()
        return PGAsk(
            iteration=self.iteration,
            policy={k: v.copy() for k, v in self.policy.items()},
            obs_mean=mean,
            obs_std=std,
            steps=cfg.steps_per_iteration // cfg.num_streams,
            streams=list(self.streams),
            noise_seeds=seeds[: cfg.num_streams],
            eval_seeds=seeds[cfg.num_streams :] if evaluate else seeds[:0],
            run_seed=cfg.seed,
        )

    # -- tell --------------------------------------------------------------------------------
    def tell(self, ask: PGAsk, res: PGResults) -> IterationResult:
        cfg = self.cfg
        if ask.iteration != self.iteration:
            raise ValueError(f"results are for iteration {ask.iteration}, not {self.iteration}")
        norm = lambda o: (o - ask.obs_mean) / ask.obs_std  # noqa: E731
        obs = np.concatenate([c["obs"] for c in res.chunks])
        next_obs = np.concatenate([c["next_obs"] for c in res.chunks])
        actions = np.concatenate([c["actions"] for c in res.chunks])
        vparams = _to_jax(self.value)
        values = np.asarray(self._value(vparams, jnp.asarray(norm(obs), jnp.float32)), np.float64)
        next_values = np.asarray(
            self._value(vparams, jnp.asarray(norm(next_obs), jnp.float32)), np.float64
        )
        adv, start = [], 0
        for c in res.chunks:
            end = start + c["rewards"].shape[0]
            adv.append(_gae(c, values[start:end], next_values[start:end], cfg.discount,
                            cfg.gae_lambda))  # fmt: skip
            start = end
        adv = np.concatenate(adv)
        targets = adv + values
        adv_n = (adv - adv.mean()) / (adv.std() + 1e-8)

        batch = {
            "obs": jnp.asarray(norm(obs), jnp.float32),
            "act": jnp.asarray(actions, jnp.float32),
            "adv": jnp.asarray(adv_n, jnp.float32),
        }
        old = _to_jax(self.policy)
        batch["logp_old"] = self._logp(old, batch["obs"], batch["act"])
        batch["mean_old"] = _mlp(old, batch["obs"])
        new, wd = self._update_policy(old, batch)
        stats = self._policy_stats(old, new, batch)
        self.policy = _to_numpy(new)
        value_loss = self._fit_value(batch["obs"], jnp.asarray(targets, jnp.float32))

        for c in res.chunks:  # observation statistics, in stream order
            self.obs_stat = self.obs_stat.merge(RunningStat.from_array(c["obs_stat"]))
        self.streams = [c["state"] for c in res.chunks]
        steps = int(obs.shape[0] + res.eval_lengths.sum())
        self.timesteps_total += steps
        self.iteration += 1
        episodes = np.concatenate([c["episode_returns"] for c in res.chunks])
        return IterationResult(
            iteration=ask.iteration + 1,
            timesteps_total=self.timesteps_total,
            timesteps=steps,
            eval_return=float(np.mean(res.eval_returns)) if res.eval_returns.size else None,
            reward_mean=float(episodes.mean()) if episodes.size else float("nan"),
            reward_max=float(episodes.max()) if episodes.size else float("nan"),
            wd_estimate=None,
            wd_flat=None,
            grad_norm=None,
            beta=cfg.beta if cfg.trust_region == "wd" else None,
            dropped_pairs=None,
            kl=stats["kl"],
            wd=wd,
            policy_loss=stats["policy_loss"],
            value_loss=value_loss,
            entropy=stats["entropy"],
            line_search_step=self._last_line_search if cfg.trust_region == "kl" else None,
        )

    # -- the policy update -------------------------------------------------------------------
    def _compile(self) -> None:
        cfg = self.cfg
        self._value = jax.jit(_value)
        self._logp = jax.jit(_log_prob)

        def surrogate(params, batch):
            ratio = jnp.exp(_log_prob(params, batch["obs"], batch["act"]) - batch["logp_old"])
            return jnp.mean(ratio * batch["adv"])

        def mean_kl(params, old_log_std, batch):
            return jnp.mean(
                _kl(batch["mean_old"], old_log_std, _mlp(params, batch["obs"]), params["log_std"])
            )

        self._surrogate = jax.jit(surrogate)
        self._mean_kl = jax.jit(mean_kl)

        # the natural-gradient step works on the flat parameter vector
        _, unravel = ravel_pytree(_to_jax(self.policy))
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
            phi_x = _phi(x, w, b)  # the old policy's samples are fixed within the iteration

            def wd_of(theta, duals):
                y = _mlp(theta, obs_k)[:, None, :] + jnp.exp(theta["log_std"]) * eps
                return _dual(duals[0], duals[1], phi_x, x, y, w, b, gamma)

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

        def vf_fit(vparams, opt_state, obs, targets, batches):
            """Minibatch Adam on the squared error; ``batches`` (k, size) row indices."""

            def step(carry, idx):
                vparams, opt_state = carry
                grads = jax.grad(lambda v: jnp.mean((_value(v, obs[idx]) - targets[idx]) ** 2))(
                    vparams
                )
                updates, opt_state = self._vf_opt.update(grads, opt_state, vparams)
                return (optax.apply_updates(vparams, updates), opt_state), None

            (vparams, opt_state), _ = jax.lax.scan(step, (vparams, opt_state), batches)
            return vparams, opt_state

        self._vf_fit = jax.jit(vf_fit)
        self._vf_loss = jax.jit(lambda v, o, t: jnp.mean((_value(v, o) - t) ** 2))
        self._last_line_search = -1

    def _update_policy(self, old: dict, batch: dict) -> tuple[dict, float | None]:
        cfg = self.cfg
        self._last_line_search = -1
        if cfg.trust_region == "kl":
            return self._natural_step(old, batch), None
        if cfg.trust_region == "none":
            params, self.pi_state = self._adam_update(old, self.pi_state, batch)
            return params, None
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
        return params, float(wd)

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

    def _policy_stats(self, old: dict, new: dict, batch: dict) -> dict:
        return {
            "kl": float(self._mean_kl(new, old["log_std"], batch)),
            "policy_loss": -float(self._surrogate(new, batch)),
            "entropy": float(jnp.sum(new["log_std"] + 0.5 * (_LOG_2PI + 1.0))),
        }

    def _fit_value(self, obs: jnp.ndarray, targets: jnp.ndarray) -> float:
        cfg = self.cfg
        n, size = obs.shape[0], cfg.vf_batch_size
        per_epoch = n // size
        batches = np.concatenate(
            [self.rng.permutation(n)[: per_epoch * size].reshape(per_epoch, size)
             for _ in range(cfg.vf_epochs)]
        )  # fmt: skip
        vparams, self.vf_state = self._vf_fit(
            _to_jax(self.value), self.vf_state, obs, targets, jnp.asarray(batches)
        )
        self.value = _to_numpy(vparams)
        return float(self._vf_loss(vparams, obs, targets))

    # -- checkpoint state --------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {
            "policy": {k: v.copy() for k, v in self.policy.items()},
            "value": {k: v.copy() for k, v in self.value.items()},
            "vf_opt": [np.asarray(x) for x in jax.tree_util.tree_leaves(self.vf_state)],
            "pi_opt": [np.asarray(x) for x in jax.tree_util.tree_leaves(self.pi_state)],
            "obs_stat": self.obs_stat.to_array(),
            "streams": [None if s is None else dict(s) for s in self.streams],
            "rng": self.rng.bit_generator.state,
            "iteration": self.iteration,
            "timesteps_total": self.timesteps_total,
        }

    def load_state_dict(self, state: dict) -> None:
        self.policy = {k: np.asarray(v, np.float64) for k, v in state["policy"].items()}
        self.value = {k: np.asarray(v, np.float64) for k, v in state["value"].items()}
        self.vf_state = _restore_tree(self.vf_state, state["vf_opt"])
        self.pi_state = _restore_tree(self.pi_state, state["pi_opt"])
        self.obs_stat = RunningStat.from_array(np.asarray(state["obs_stat"]))
        self.streams = [
            None if s is None else StreamState.from_dict(s).to_dict() for s in state["streams"]
        ]
        self.rng.bit_generator.state = state["rng"]
        self.iteration = int(state["iteration"])
        self.timesteps_total = int(state["timesteps_total"])

    @property
    def theta(self) -> np.ndarray:
        """The policy's parameters as one flat vector (for the best-policy bookkeeping)."""
        return np.concatenate([v.ravel() for v in self.policy.values()])


def _restore_tree(template, leaves: list) -> object:
    treedef = jax.tree_util.tree_structure(template)
    old = jax.tree_util.tree_leaves(template)
    return jax.tree_util.tree_unflatten(
        treedef,
        [jnp.asarray(np.asarray(x), dtype=o.dtype) for x, o in zip(leaves, old, strict=True)],
    )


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
