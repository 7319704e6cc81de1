"""What the policy-gradient learners share (JAX on the master; :mod:`bges.pg.trpo`,
:mod:`bges.pg.ppo`, :mod:`bges.pg.bgpg` build on it, and :mod:`bges.pg.repulsion` on its
:class:`StreamLearner`).

:class:`StreamLearner` is what every learner on rollout streams has: the observation
statistics the workers normalise with, the streams' states, the seeds of an iteration's
chunks and eval episodes, the counters, and their checkpoint state.
:class:`PGLearner` is the ask/tell skeleton of one policy with a value network: ``ask``
freezes the observation statistics and hands the Gaussian policy and the rollout streams'
states to the workers; ``tell`` builds the batch (values, GAE advantages with γ =
``discount`` and λ = ``gae_lambda``, normalised), calls the subclass's
:meth:`~PGLearner.update_policy`, fits the value network (``vf_epochs`` epochs of minibatch
Adam at ``vf_lr``) and reports an :class:`~bges.common.records.IterationResult`. The networks
are tanh MLPs: the policy's mean (:mod:`bges.pg.gaussian`, same parameters as NumPy arrays on
the workers) with a state-independent log-std, and a separate value network.
"""

from __future__ import annotations

import functools
import math
from collections import OrderedDict
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax

from bges.common.records import IterationResult
from bges.common.running_stat import RunningStat
from bges.common.tasks import NeedsRollouts
from bges.pg.gaussian import init_params
from bges.pg.settings import PG_SETTINGS
from bges.pg.streams import PGAsk, PGResults, StreamState, load_streams, streams_state

__all__ = [
    "PGLearner",
    "StreamLearner",
    "compile_key",
    "gae",
    "gaussian_kl",
    "log_prob",
    "mlp",
    "shared_jit",
    "value",
]

LOG_2PI = math.log(2.0 * math.pi)


# -- networks (JAX) -------------------------------------------------------------------------


def mlp(params: dict, x: jnp.ndarray, activation: str = "tanh") -> jnp.ndarray:
    """The MLP of :mod:`bges.pg.gaussian` (``w_k`` (in, out), ``b_k``; tanh or ReLU hidden
    units), in JAX."""
    last = sum(1 for k in params if k.startswith("w")) - 1
    act = jnp.tanh if activation == "tanh" else jax.nn.relu
    h = x
    for k in range(last):
        h = act(h @ params[f"w{k}"] + params[f"b{k}"])
    return h @ params[f"w{last}"] + params[f"b{last}"]


def log_prob(
    params: dict, obs: jnp.ndarray, act: jnp.ndarray, activation: str = "tanh"
) -> jnp.ndarray:
    """log π_θ(a | s) of the Gaussian policy, (n,)."""
    log_std = params["log_std"]
    z = (act - mlp(params, obs, activation)) * jnp.exp(-log_std)
    return -0.5 * jnp.sum(z * z + 2.0 * log_std + LOG_2PI, axis=-1)


def gaussian_kl(old_mean, old_log_std, new_mean, new_log_std) -> jnp.ndarray:
    """KL(N_old ‖ N_new) per row, diagonal Gaussians."""
    var_old, var_new = jnp.exp(2 * old_log_std), jnp.exp(2 * new_log_std)
    return jnp.sum(
        new_log_std - old_log_std + (var_old + (old_mean - new_mean) ** 2) / (2 * var_new) - 0.5,
        axis=-1,
    )


def value(vparams: dict, obs: jnp.ndarray) -> jnp.ndarray:
    """V(s), (n,)."""
    return mlp(vparams, obs)[..., 0]


def to_jax(tree: dict) -> dict:
    """A dict of arrays as float32 JAX arrays, in its key order (cast by NumPy, moved in one
    transfer)."""
    leaves = jax.device_put([np.asarray(v, dtype=np.float32) for v in tree.values()])
    return dict(zip(tree, leaves, strict=True))


def to_numpy(tree: dict) -> dict:
    return {k: np.asarray(v, dtype=np.float64) for k, v in tree.items()}


def gae(
    rewards: np.ndarray,
    terminated: np.ndarray,
    truncated: np.ndarray,
    values: np.ndarray,
    next_values: np.ndarray,
    discount: float,
    lam: float,
) -> np.ndarray:
    """GAE advantages of one stream's contiguous chunk, all arrays (T,); the chunk's last step
    and every truncated step bootstrap with V(s'), a terminated one does not."""
    term = terminated
    done = term | truncated
    delta = rewards + discount * next_values * (~term) - values
    adv = np.zeros_like(delta)
    running = 0.0
    for t in range(delta.shape[0] - 1, -1, -1):
        running = delta[t] + discount * lam * running * (0.0 if done[t] else 1.0)
        adv[t] = running
    return adv


def normalized_obs(ask: PGAsk, obs: np.ndarray) -> np.ndarray:
    """Observations ``obs`` (n, obs_dim) as ``ask``'s policy saw them: normalised by its
    frozen statistics, clipped at ±``obs_clip`` if set."""
    z = (obs - ask.obs_mean) / ask.obs_std
    return z if ask.obs_clip is None else np.clip(z, -ask.obs_clip, ask.obs_clip)


def restore_tree(template, leaves: list) -> object:
    """An optax state of ``template``'s structure from its saved leaves."""
    treedef = jax.tree_util.tree_structure(template)
    old = jax.tree_util.tree_leaves(template)
    arrays = [jnp.asarray(np.asarray(x), dtype=o.dtype) for x, o in zip(leaves, old, strict=True)]
    return jax.tree_util.tree_unflatten(treedef, arrays)


# -- compiled functions shared by the learners of one setting -------------------------------

#: config keys that no learner's compiled function reads (declared ``compiled=False``: the
#: service's, the Python side of the batch — GAE, observation normalisation, the WD line
#: search — and the input shapes, which ``jax.jit`` keys on itself). Every other key of an
#: algorithm is part of :func:`compile_key`.
NOT_COMPILED = frozenset(
    k for s in PG_SETTINGS.values() for k, f in s.fields.items() if not f.metadata["compiled"]
)

_SHARED: OrderedDict = OrderedDict()  # (compile key, name, jit) -> jitted function, newest last
_SHARED_MAX = 256


def compile_key(owner: type, cfg, obs_dim: int, act_dim: int) -> tuple:
    """What a learner's compiled functions depend on: its class, the env's sizes and every
    key of its algorithm declared ``compiled`` (their floats exactly, by ``repr``)."""
    fields = PG_SETTINGS[cfg.algo].fields
    keys = sorted(k for k, f in fields.items() if f.metadata["compiled"])
    return owner, obs_dim, act_dim, tuple((k, repr(getattr(cfg, k))) for k in keys)


def shared_jit(key: tuple, name: str, fn: Callable) -> Callable:
    """``jax.jit(fn)``, made once per ``(key, name)``: a later learner with the same
    :func:`compile_key` gets the first one's jitted function (traced and compiled once per
    input shape), not a fresh compilation. ``fn`` must depend on nothing but the key. A
    stand-in for ``jax.jit`` (a test that traces without compiling) gets entries of its own."""
    entry = (key, name, jax.jit)
    shared = _SHARED.get(entry)
    if shared is None:
        shared = _SHARED[entry] = jax.jit(fn)
        if len(_SHARED) > _SHARED_MAX:
            _SHARED.popitem(last=False)
    else:
        _SHARED.move_to_end(entry)
    return shared


# -- the learner skeleton -------------------------------------------------------------------


class StreamLearner:
    """The part of a learner on rollout streams that is not its update; ``cfg`` is a
    validated Config. Subclasses hold their policies and streams and build their asks from
    :meth:`member_ask`."""

    #: hidden units of the policies' mean networks as the workers run them
    activation: str = "tanh"
    #: the discount of the running return the rewards are scaled by (None: no scaling)
    return_discount: float | None = None

    def __init__(self, cfg, obs_dim: int, act_dim: int):
        self.cfg = cfg
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.obs_stat = RunningStat.zeros(obs_dim)
        self.rng = np.random.default_rng(cfg.seed)
        self.iteration = 0
        self.timesteps_total = 0

    def normalization(self) -> tuple[np.ndarray, np.ndarray]:
        return self.obs_stat.normalization(self.cfg.obs_norm)

    def member_ask(
        self,
        policy: dict,
        streams: list[StreamState | None],
        run_seed: int,
        evaluate: bool = True,
    ) -> PGAsk:
        """One policy's part of this iteration's ask: the chunks' noise seeds and the eval
        seeds (eval episodes every ``eval_every`` iterations and at the last, unless not
        ``evaluate``) from ``rng``."""
        cfg = self.cfg
        seeds = self.rng.integers(0, 2**31 - 1, size=cfg.num_streams + cfg.eval_episodes)
        n = self.iteration + 1
        evaluate = evaluate and (n % cfg.eval_every == 0 or n == cfg.iterations)
        mean, std = self.normalization()
        return PGAsk(
            iteration=self.iteration,
            policy={k: v.copy() for k, v in policy.items()},
            obs_mean=mean,
            obs_std=std,
            steps=cfg.steps_per_iteration // cfg.num_streams,
            streams=list(streams),
            noise_seeds=seeds[: cfg.num_streams],
            eval_seeds=seeds[cfg.num_streams :] if evaluate else seeds[:0],
            run_seed=run_seed,
            obs_clip=cfg.obs_clip or None,
            return_discount=self.return_discount,
            activation=self.activation,
            chunk_streams=cfg.chunk_streams,
        )

    def check_iteration(self, ask) -> None:
        if ask.iteration != self.iteration:
            raise ValueError(f"results are for iteration {ask.iteration}, not {self.iteration}")

    def absorb(self, res: PGResults) -> list[StreamState]:
        """Merge the chunks' observation statistics (in stream order) and return where each
        stream stands now."""
        for c in res.chunks:
            self.obs_stat = self.obs_stat.merge(RunningStat.from_array(c.obs_stat))
        return [c.state for c in res.chunks]

    def count(self, timesteps: int) -> None:
        """The iteration is done: ``timesteps`` more environment steps."""
        self.timesteps_total += timesteps
        self.iteration += 1

    def stream_learner_state(self) -> dict:
        """Checkpoint state of this part (streams excepted: their layout is the subclass's)."""
        return {
            "obs_stat": self.obs_stat.to_array(),
            "rng": self.rng.bit_generator.state,
            "iteration": self.iteration,
            "timesteps_total": self.timesteps_total,
        }

    def load_stream_learner_state(self, state: dict) -> None:
        self.obs_stat = RunningStat.from_array(np.asarray(state["obs_stat"]))
        self.rng.bit_generator.state = state["rng"]
        self.iteration = int(state["iteration"])
        self.timesteps_total = int(state["timesteps_total"])


class PGLearner(StreamLearner):
    """Ask/tell skeleton of a policy-gradient learner; ``cfg`` is a validated Config.

    Subclasses implement :meth:`update_policy`; they may add state through
    :meth:`extra_state` / :meth:`load_extra_state`.
    """

    def __init__(self, cfg, obs_dim: int, act_dim: int):
        super().__init__(cfg, obs_dim, act_dim)
        init = np.random.default_rng([cfg.seed, 0x7E7A])
        ortho = cfg.policy_init == "orthogonal"
        self.policy = init_params(
            init, obs_dim, act_dim, cfg.hidden_sizes, out_scale=0.01, orthogonal=ortho
        )
        vparams = init_params(init, obs_dim, 1, cfg.hidden_sizes, out_scale=1.0, orthogonal=ortho)
        vparams.pop("log_std")
        self.value = vparams
        # the value optimizer's state does not depend on its step, so a learner that fits the
        # value otherwise (PPO's joint loss) keeps the same state without reading ``vf_lr``
        self._vf_opt = optax.adam(cfg.vf_lr if self.fits_value else 0.0)
        self._pi_opt = optax.adam(cfg.policy_lr)
        self.vf_state = self._vf_opt.init(to_jax(self.value))
        self.pi_state = self._pi_opt.init(to_jax(self.policy))
        self.streams: list[StreamState | None] = [None] * cfg.num_streams
        self._jit_key = compile_key(type(self), cfg, obs_dim, act_dim)
        self._compile_common()

    # -- ask ---------------------------------------------------------------------------------
    def ask(self) -> PGAsk:
        return self.member_ask(self.policy, self.streams, self.cfg.seed)

    #: whether :meth:`tell` fits the value network by its own Adam (``vf_epochs`` epochs of
    #: ``vf_batch_size`` minibatches at ``vf_lr``); PPO fits it in its joint loss instead
    fits_value: bool = True

    def scaled_rewards(self, res: PGResults) -> list[np.ndarray]:
        """Each chunk's rewards as the advantages see them (the learners' own by default)."""
        return [c.rewards for c in res.chunks]

    # -- tell --------------------------------------------------------------------------------
    def batch(self, ask: PGAsk, res: PGResults) -> tuple[dict, np.ndarray]:
        """The update's batch as JAX arrays (``obs`` normalised, ``act``, ``adv`` normalised,
        ``logp_old``, ``mean_old``, ``values``, ``returns``) and the value targets (n,)."""
        cfg = self.cfg
        norm = functools.partial(normalized_obs, ask)
        obs = norm(np.concatenate([c.obs for c in res.chunks])).astype(np.float32)
        next_obs = norm(np.concatenate([c.next_obs for c in res.chunks])).astype(np.float32)
        actions = np.concatenate([c.actions for c in res.chunks]).astype(np.float32)
        n = obs.shape[0]
        both = self._value(to_jax(self.value), np.concatenate([obs, next_obs]))
        values, next_values = np.split(np.asarray(both, np.float64), [n])
        adv, start = [], 0
        for c, rewards in zip(res.chunks, self.scaled_rewards(res), strict=True):
            end = start + rewards.shape[0]
            v, v_next = values[start:end], next_values[start:end]
            adv.append(
                gae(rewards, c.terminated, c.truncated, v, v_next, cfg.discount, cfg.gae_lambda)
            )
            start = end
        adv = np.concatenate(adv)
        targets = adv + values
        adv_n = (adv - adv.mean()) / (adv.std() + 1e-8)
        f32 = np.float32
        batch = to_jax(
            {
                "obs": obs,
                "act": actions,
                "adv": adv_n.astype(f32),
                "adv_raw": adv.astype(f32),
                "values": values.astype(f32),
                "returns": targets.astype(f32),
            }
        )
        batch["logp_old"], batch["mean_old"] = self._old_policy(
            to_jax(self.policy), batch["obs"], batch["act"]
        )
        return batch, targets

    def update_policy(self, old: dict, batch: dict) -> tuple[dict, dict]:
        """The new policy parameters and the metrics the update adds (IterationResult
        fields such as ``wd``, ``line_search_step``)."""
        raise NotImplementedError

    def fit_value(self, batch: dict) -> float:
        """Minibatch Adam on the value network's squared error; its MSE afterwards."""
        cfg = self.cfg
        obs, targets = batch["obs"], batch["returns"]
        n, size = obs.shape[0], cfg.vf_batch_size
        per_epoch = n // size
        batches = np.concatenate(
            [
                self.rng.permutation(n)[: per_epoch * size].reshape(per_epoch, size)
                for _ in range(cfg.vf_epochs)
            ]
        )
        vparams, self.vf_state = self._vf_fit(
            to_jax(self.value), self.vf_state, obs, targets, jnp.asarray(batches)
        )
        self.value = to_numpy(vparams)
        return float(self._vf_loss(vparams, obs, targets))

    def tell(self, ask: PGAsk, res: PGResults) -> IterationResult | NeedsRollouts:
        """The iteration's update from ``ask``'s rollouts. A learner that needs more rollouts
        within the iteration (BGPG with ``bgpg_fresh``) returns
        :data:`~bges.common.tasks.NEEDS_ROLLOUTS`; its next :meth:`ask` is then for those,
        and the iteration ends at the tell that returns a result
        (:func:`bges.common.tasks.iterate`)."""
        self.check_iteration(ask)
        batch, _ = self.batch(ask, res)
        old = to_jax(self.policy)
        new, info = self.update_policy(old, batch)
        return self.finish(res, batch, old, new, info, res.timesteps)

    def finish(
        self,
        res: PGResults,
        batch: dict,
        old: dict,
        new: dict,
        info: dict,
        steps: int,
        latest: PGResults | None = None,
    ) -> IterationResult:
        """The iteration's end: θ ← ``new``, the value fit on ``batch``, the streams where
        ``latest`` (default ``res``) left them, ``steps`` more timesteps, and the record
        (returns of ``res``)."""
        stats = {
            "kl": float(self._mean_kl(new, old["log_std"], batch)),
            "policy_loss": -float(self._surrogate(new, batch)),
            "entropy": float(jnp.sum(new["log_std"] + 0.5 * (LOG_2PI + 1.0))),
        }
        self.policy = to_numpy(new)
        value_loss = info.pop("value_loss", None)
        if value_loss is None:
            value_loss = self.fit_value(batch)
        self.streams = self.absorb(res if latest is None else latest)
        self.count(steps)
        episodes = res.episode_returns
        return IterationResult(
            iteration=self.iteration,
            timesteps_total=self.timesteps_total,
            timesteps=steps,
            eval_return=float(np.mean(res.eval_returns)) if res.eval_returns.size else None,
            reward_mean=float(episodes.mean()) if episodes.size else float("nan"),
            reward_max=float(episodes.max()) if episodes.size else float("nan"),
            value_loss=value_loss,
            **stats,
            **info,
        )

    # -- compiled pieces shared by the learners ----------------------------------------------
    def _jit(self, name: str, fn: Callable) -> Callable:
        """The jitted ``fn`` of this learner's setting (:func:`shared_jit`)."""
        return shared_jit(self._jit_key, name, fn)

    def _compile_common(self) -> None:
        self._value = self._jit("value", value)
        self._logp = self._jit("logp", log_prob)
        # log π_old(a|s) and the old policy's mean action, at once
        self._old_policy = self._jit("old_policy", lambda p, o, a: (log_prob(p, o, a), mlp(p, o)))

        def surrogate(params, batch):
            ratio = jnp.exp(log_prob(params, batch["obs"], batch["act"]) - batch["logp_old"])
            return jnp.mean(ratio * batch["adv"])

        def mean_kl(params, old_log_std, batch):
            return jnp.mean(
                gaussian_kl(
                    batch["mean_old"], old_log_std, mlp(params, batch["obs"]), params["log_std"]
                )
            )

        self.surrogate_fn, self.mean_kl_fn = surrogate, mean_kl
        self._surrogate = self._jit("surrogate", surrogate)
        self._mean_kl = self._jit("mean_kl", mean_kl)

        def vf_fit(vparams, opt_state, obs, targets, batches):
            """Minibatch Adam on the squared error; ``batches`` (k, size) row indices."""

            def step(carry, idx):
                vparams, opt_state = carry
                grads = jax.grad(lambda v: jnp.mean((value(v, obs[idx]) - targets[idx]) ** 2))(
                    vparams
                )
                updates, opt_state = self._vf_opt.update(grads, opt_state, vparams)
                return (optax.apply_updates(vparams, updates), opt_state), None

            (vparams, opt_state), _ = jax.lax.scan(step, (vparams, opt_state), batches)
            return vparams, opt_state

        self._vf_fit = self._jit("vf_fit", vf_fit)
        self._vf_loss = self._jit("vf_loss", lambda v, o, t: jnp.mean((value(v, o) - t) ** 2))

    # -- checkpoint state --------------------------------------------------------------------
    def extra_state(self) -> dict:
        return {}

    def load_extra_state(self, state: dict) -> None:
        pass

    def state_dict(self) -> dict:
        return {
            "policy": {k: v.copy() for k, v in self.policy.items()},
            "value": {k: v.copy() for k, v in self.value.items()},
            "vf_opt": [np.asarray(x) for x in jax.tree_util.tree_leaves(self.vf_state)],
            "pi_opt": [np.asarray(x) for x in jax.tree_util.tree_leaves(self.pi_state)],
            "streams": streams_state(self.streams),
            **self.stream_learner_state(),
            **self.extra_state(),
        }

    def load_state_dict(self, state: dict) -> None:
        self.policy = {k: np.asarray(v, np.float64) for k, v in state["policy"].items()}
        self.value = {k: np.asarray(v, np.float64) for k, v in state["value"].items()}
        self.vf_state = restore_tree(self.vf_state, state["vf_opt"])
        self.pi_state = restore_tree(self.pi_state, state["pi_opt"])
        self.streams = load_streams(state["streams"])
        self.load_stream_learner_state(state)
        self.load_extra_state(state)

    @property
    def theta(self) -> np.ndarray:
        """The policy's parameters as one flat vector."""
        return np.concatenate([v.ravel() for v in self.policy.values()])
