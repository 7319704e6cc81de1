"""Two policies that repel or attract (Alg. 8, App. B.4): behaviour-guided REINFORCE.

The master holds two stochastic policies π^a, π^b (Gaussian noise of fixed std
``action_noise`` added to the mean velocity of an MLP, :mod:`bges.pg.gaussian`) and one pair of
behavioural test functions: λ^a = λ1 on π^a's side and λ^b = λ2 on π^b's side of the
entropy-regularised dual between their trajectory embeddings (Alg. 1, the random-feature
:class:`~bges.behavior.wasserstein.WassersteinRegularizer`). One iteration
(:meth:`PairLearner.tell`):

1. M trajectories of each policy (``steps_per_iteration`` / ``horizon`` per policy, whole
   episodes: every stream's chunk is a whole number of them); embedding Φ(τ) =
   (1/H) Σ_{t=1..H} (x_t − x_0), the mean displacement along x (observation entry 0);
   cost C = |Φ − Φ'|² (``cost = "sqeuclidean"`` in one dimension).
2. Algorithm 1 on μ = {Φ(τ^a_i)}, ν = {Φ(τ^b_j)} updates λ^a, λ^b (warm-started, as BGES).
3. Surrogate rewards (:func:`pair_scores`): each trajectory's share of the dual objective
   E_μ λ1 − E_ν λ2 − γ E_{μ⊗ν} exp((λ1 − λ2 − C)/γ) at the current test functions,
   R̃_a(τ^a_i) = R(τ^a_i) + β·(λ1(Φ^a_i) − γ·mean_j w_ij),
   R̃_b(τ^b_j) = R(τ^b_j) + β·(−λ2(Φ^b_j) − γ·mean_i w_ij),
   with w_ij = exp((λ1(Φ^a_i) − λ2(Φ^b_j) − C_ij)/γ) after the closed-form constant shift of
   λ1 that makes mean_ij w_ij = 1 (the log-partition form Algorithm 1 fits,
   :mod:`bges.behavior.dual`). Averaging over the M × M product of the two batches is Alg. 8's
   expectation over P̂_{π^a} ⊗ P̂_{π^b}. The expectation of β·score under a policy's trajectories
   is β·WD_γ, so β > 0 pushes the two behaviours apart, β < 0 pulls them together, β = 0 leaves two
   independent REINFORCE learners.
4. For each policy one REINFORCE step (Adam, ``policy_lr``) on
   mean_i Â_i Σ_t ∇ log π(a_t | s_t), Â = R̃ standardised over the batch (a mean baseline;
   dividing by the std only rescales the step, which Adam undoes).

Departures from Alg. 8 as printed, and why: the printed surrogates add +βγ·exp(…) for both
policies; the dual subtracts that term, so its sign is flipped here (with the printed sign
a policy would be rewarded for violating the dual's constraint). The printed loop scores with
the test functions of the previous iteration and updates them after the policy step (step 5);
here they are updated on this iteration's trajectories first and then score them, the order
BGES uses (Alg. 7), so the first iteration already has a behaviour signal.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import optax

from bges.behavior.wasserstein import WassersteinRegularizer
from bges.common.records import IterationResult
from bges.common.schedules import make_beta_schedule
from bges.pg.gaussian import init_params
from bges.pg.learner import (
    StreamLearner,
    compile_key,
    log_prob,
    restore_tree,
    shared_jit,
    to_numpy,
)
from bges.pg.streams import (
    PairAsk,
    PairResults,
    PGResults,
    StreamState,
    load_streams,
    streams_state,
)

__all__ = ["MEMBERS", "PairLearner", "episodes", "pair_scores"]

MEMBERS = ("a", "b")


def episodes(res: PGResults, horizon: int) -> dict[str, np.ndarray]:
    """One policy's batch as whole episodes of ``horizon`` steps.

    Returns ``obs``, ``next_obs`` (M, H, d), ``actions`` (M, H, a), ``returns`` (M,),
    ``embedding`` (M,) the mean x-displacement Φ(τ) = (1/H) Σ_t (x_t − x_0), ``final`` (M, d)
    the last states.
    """

    def whole(steps: np.ndarray) -> np.ndarray:  # (T, …) → (T / H, H, …)
        return steps.reshape(-1, horizon, *steps.shape[1:])

    obs, next_obs, actions, rewards = [], [], [], []
    for c in res.chunks:
        if c.steps % horizon or c.terminated.any() or np.any(c.episode_lengths != horizon):
            raise ValueError(
                f"algo = 'repulsion' needs episodes of exactly horizon = {horizon} steps "
                "(an env that never terminates, chunks of whole episodes)"
            )
        obs.append(whole(c.obs))
        next_obs.append(whole(c.next_obs))
        actions.append(whole(c.actions))
        rewards.append(whole(c.rewards))
    out = {
        "obs": np.concatenate(obs),
        "next_obs": np.concatenate(next_obs),
        "actions": np.concatenate(actions),
        "returns": np.concatenate(rewards).sum(axis=1),
    }
    out["embedding"] = out["next_obs"][:, :, 0].mean(axis=1) - out["obs"][:, 0, 0]
    out["final"] = out["next_obs"][:, -1, :]
    return out


def pair_scores(
    reg: WassersteinRegularizer, x: np.ndarray, y: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Each trajectory's share of the exp-form dual at the current λ1, λ2 (Alg. 8 step 2).

    Args:
        reg: the test functions, updated on (x, y).
        x: (n,) embeddings of π^a's trajectories (μ); y: (m,) of π^b's (ν).

    Returns:
        (n,) scores λ1(x_i) − γ·mean_j w_ij and (m,) scores −λ2(y_j) − γ·mean_i w_ij (cost
        units), w as in the module docstring; their means add up to the dual's value
        (up to the constant γ), a lower bound on WD_γ(μ, ν).
    """
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    l1, l2 = reg.lambda1(x[:, None]), reg.lambda2(y[:, None])
    gamma = reg.gamma * (reg.cost_scale if reg.relative_gamma else 1.0)
    logits = (l1[:, None] - l2[None, :] - (x[:, None] - y[None, :]) ** 2) / gamma
    top = logits.max()
    log_mean = top + math.log(np.mean(np.exp(logits - top)))
    w = np.exp(logits - log_mean)  # the shift of λ1 by −γ·log_mean makes mean(w) = 1
    return l1 - gamma * w.mean(axis=1), -l2 - gamma * w.mean(axis=0)


class PairLearner(StreamLearner):
    """The learner of ``algo = "repulsion"`` (Alg. 8); ``cfg`` is a validated Config.

    Ask/tell like the other learners, on the same :class:`~bges.pg.learner.StreamLearner`
    (observation statistics shared by both policies, stream states, seeds, counters):
    :meth:`ask` gives a :class:`~bges.pg.streams.PairAsk` (one
    :class:`~bges.pg.streams.PGAsk` per policy), :meth:`tell` takes its
    :class:`~bges.pg.streams.PairResults`.
    """

    def __init__(self, cfg, obs_dim: int, act_dim: int):
        super().__init__(cfg, obs_dim, act_dim)
        self.activation = cfg.activation
        init = np.random.default_rng([cfg.seed, 0xA8])
        log_std = math.log(cfg.action_noise)
        self.policies = [
            init_params(init, obs_dim, act_dim, cfg.hidden_sizes, out_scale=0.01, log_std=log_std)
            for _ in MEMBERS
        ]
        self._opt = optax.adam(cfg.policy_lr)
        self.opt_states = [self._opt.init(self._trainable(p)) for p in self.policies]
        self.reg = WassersteinRegularizer.from_config(cfg, 1)
        self.schedule = make_beta_schedule(cfg)
        self.streams: list[list[StreamState | None]] = [[None] * cfg.num_streams for _ in MEMBERS]
        activation = cfg.activation

        def loss(trainable, log_std, obs, act, adv):
            params = {**trainable, "log_std": log_std}
            logp = log_prob(params, obs.reshape(-1, obs.shape[-1]), act.reshape(-1, act.shape[-1]),
                            activation)  # fmt: skip
            return -jnp.mean(adv * logp.reshape(adv.shape[0], -1).sum(axis=1))

        def step(trainable, opt_state, log_std, obs, act, adv):
            value, grads = jax.value_and_grad(loss)(trainable, log_std, obs, act, adv)
            updates, opt_state = self._opt.update(grads, opt_state, trainable)
            return optax.apply_updates(trainable, updates), opt_state, value

        self._step = shared_jit(compile_key(type(self), cfg, obs_dim, act_dim), "step", step)

    @staticmethod
    def _trainable(policy: dict) -> dict:
        """The mean network's parameters (the noise std is fixed)."""
        return {k: jnp.asarray(v, jnp.float32) for k, v in policy.items() if k != "log_std"}

    # -- ask ---------------------------------------------------------------------------------
    def run_seed(self, member: int) -> int:
        """Seed of member ``member``'s env resets (distinct per policy and run seed)."""
        return 2 * self.cfg.seed + member

    def ask(self) -> PairAsk:
        members = tuple(
            self.member_ask(policy, self.streams[k], self.run_seed(k))
            for k, policy in enumerate(self.policies)
        )
        return PairAsk(iteration=self.iteration, members=members)

    # -- tell --------------------------------------------------------------------------------
    def tell(self, ask: PairAsk, res: PairResults) -> IterationResult:
        self.check_iteration(ask)
        cfg = self.cfg
        batches = [episodes(r, cfg.horizon) for r in res.members]
        x, y = batches[0]["embedding"], batches[1]["embedding"]
        evals = np.concatenate([r.eval_returns for r in res.members])
        eval_return = float(evals.mean()) if evals.size else None
        beta = self.schedule.step(self.iteration, eval_return)
        wd = self.reg.update(x[:, None], y[:, None])
        scores = pair_scores(self.reg, x, y)
        losses = []
        for k, (batch, score) in enumerate(zip(batches, scores, strict=True)):
            surrogate = batch["returns"] + beta * score
            adv = (surrogate - surrogate.mean()) / (surrogate.std() + 1e-8)
            mean = ask.members[k].obs_mean
            obs = (batch["obs"] - mean) / ask.members[k].obs_std
            trainable, self.opt_states[k], value = self._step(
                self._trainable(self.policies[k]),
                self.opt_states[k],
                jnp.asarray(self.policies[k]["log_std"], jnp.float32),
                jnp.asarray(obs, jnp.float32),
                jnp.asarray(batch["actions"], jnp.float32),
                jnp.asarray(adv, jnp.float32),
            )
            self.policies[k] = {**to_numpy(trainable), "log_std": self.policies[k]["log_std"]}
            losses.append(float(value))
        self.streams = [self.absorb(r) for r in res.members]  # π^a's statistics first
        steps = res.timesteps
        self.count(steps)
        returns = np.concatenate([b["returns"] for b in batches])
        return IterationResult(
            iteration=ask.iteration + 1,
            timesteps_total=self.timesteps_total,
            timesteps=steps,
            eval_return=eval_return,
            reward_mean=float(returns.mean()),
            reward_max=float(returns.max()),
            wd_estimate=wd,
            wd_flat=int(self.reg.flat),
            beta=beta,
            policy_loss=float(np.mean(losses)),
            embedding_a=float(x.mean()),
            embedding_b=float(y.mean()),
            right_a=float(np.mean(batches[0]["final"][:, 0] > 0)),
            right_b=float(np.mean(batches[1]["final"][:, 0] > 0)),
        )

    # -- checkpoint state --------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {
            "policies": [{k: v.copy() for k, v in p.items()} for p in self.policies],
            "pi_opts": [
                [np.asarray(x) for x in jax.tree_util.tree_leaves(s)] for s in self.opt_states
            ],
            "regularizer": self.reg.state_dict(),
            **self.schedule.state_dict(),
            "streams": [streams_state(m) for m in self.streams],
            **self.stream_learner_state(),
        }

    def load_state_dict(self, state: dict) -> None:
        self.policies = [
            {k: np.asarray(v, np.float64) for k, v in p.items()} for p in state["policies"]
        ]
        self.opt_states = [
            restore_tree(s, leaves)
            for s, leaves in zip(self.opt_states, state["pi_opts"], strict=True)
        ]
        self.reg.load_state_dict(state["regularizer"])
        self.schedule.load_state_dict(state)
        self.streams = [load_streams(m) for m in state["streams"]]
        self.load_stream_learner_state(state)

    @property
    def theta(self) -> np.ndarray:
        """Both policies' parameters as one flat vector (π^a's first)."""
        return np.concatenate([v.ravel() for p in self.policies for v in p.values()])
