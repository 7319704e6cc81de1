"""PPO-clip (Schulman et al. 2017) on the policy-gradient skeleton of :mod:`bges.pg.learner`.

The update follows the well-known single-file implementation whose MuJoCo returns the
results compare against: ``ppo_epochs`` epochs of ``ppo_minibatches`` minibatches over the
batch, advantages normalised per minibatch, the clipped surrogate
max(−A·r, −A·clip(r, 1 − ε, 1 + ε)) with ε = ``clip_coef``, a clipped value loss
½·max((V − R)², (V_old + clip(V − V_old, −ε, ε) − R)²) weighted by ``vf_coef``, an entropy
bonus ``ent_coef``, one Adam (eps 1e-5) over the policy and the value network together, the
global gradient norm clipped at ``max_grad_norm`` and the step size annealed linearly to 0
over the run (``anneal_lr``). With ``reward_scaling`` the rewards are divided by the running
standard deviation of the discounted return (clipped to ±10, as gymnasium's NormalizeReward
and TransformReward do), and with ``obs_clip`` the normalised observations are clipped.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax

from bges.common.running_stat import RunningStat
from bges.pg.learner import PGLearner, log_prob, restore_tree, to_jax, to_numpy, value
from bges.pg.streams import PGResults

__all__ = ["PPO"]

_REWARD_CLIP = 10.0


class PPO(PGLearner):
    """The learner of ``algo = "ppo"``; ``cfg`` is a validated Config."""

    fits_value = False  # the value network learns in the joint loss

    def __init__(self, cfg, obs_dim: int, act_dim: int):
        super().__init__(cfg, obs_dim, act_dim)
        self.return_discount = cfg.discount if cfg.reward_scaling else None
        self.return_stat = RunningStat.zeros(1)
        per_iteration = cfg.ppo_epochs * cfg.ppo_minibatches

        def rate(count):
            if not cfg.anneal_lr:
                return cfg.policy_lr
            return cfg.policy_lr * (1.0 - (count // per_iteration) / cfg.iterations)

        self._opt = optax.chain(
            optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(rate, eps=1e-5)
        )
        self.opt_state = self._opt.init((to_jax(self.policy), to_jax(self.value)))
        self._compile_ppo()

    def scaled_rewards(self, res: PGResults) -> list[np.ndarray]:
        if not self.cfg.reward_scaling:
            return super().scaled_rewards(res)
        for c in res.chunks:  # the statistics include this batch, as NormalizeReward's do
            self.return_stat = self.return_stat.merge(
                RunningStat.from_batch(c.disc_returns[:, None])
            )
        std = float(np.sqrt(self.return_stat.var[0]))
        return [np.clip(c.rewards / (std + 1e-8), -_REWARD_CLIP, _REWARD_CLIP) for c in res.chunks]

    def _compile_ppo(self) -> None:
        cfg = self.cfg

        def loss(params, mb):
            policy, vparams = params
            logp = log_prob(policy, mb["obs"], mb["act"])
            ratio = jnp.exp(logp - mb["logp_old"])
            adv = mb["adv_raw"]
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
            pg = jnp.maximum(
                -adv * ratio, -adv * jnp.clip(ratio, 1 - cfg.clip_coef, 1 + cfg.clip_coef)
            ).mean()
            v = value(vparams, mb["obs"])
            v_clipped = mb["values"] + jnp.clip(v - mb["values"], -cfg.clip_coef, cfg.clip_coef)
            v_loss = 0.5 * jnp.maximum((v - mb["returns"]) ** 2, (v_clipped - mb["returns"]) ** 2)
            entropy = jnp.sum(policy["log_std"] + 0.5 * (1.0 + jnp.log(2 * jnp.pi)))
            return pg - cfg.ent_coef * entropy + cfg.vf_coef * v_loss.mean()

        def update(params, opt_state, batch, minibatches):
            def step(carry, idx):
                params, opt_state = carry
                mb = {k: v[idx] for k, v in batch.items()}
                grads = jax.grad(loss)(params, mb)
                updates, opt_state = self._opt.update(grads, opt_state, params)
                return (optax.apply_updates(params, updates), opt_state), None

            (params, opt_state), _ = jax.lax.scan(step, (params, opt_state), minibatches)
            return params, opt_state

        self._ppo_update = self._jit("ppo_update", update)

    def update_policy(self, old: dict, batch: dict) -> tuple[dict, dict]:
        cfg = self.cfg
        n = batch["obs"].shape[0]
        size = n // cfg.ppo_minibatches
        order = np.concatenate([self.rng.permutation(n) for _ in range(cfg.ppo_epochs)])
        minibatches = jnp.asarray(order.reshape(-1, size))
        keys = ("obs", "act", "adv_raw", "logp_old", "values", "returns")
        (policy, vparams), self.opt_state = self._ppo_update(
            (old, to_jax(self.value)), self.opt_state, {k: batch[k] for k in keys}, minibatches
        )
        self.value = to_numpy(vparams)
        value_loss = float(self._vf_loss(vparams, batch["obs"], batch["returns"]))
        return policy, {"value_loss": value_loss}

    def extra_state(self) -> dict:
        return {
            "ppo_opt": [np.asarray(x) for x in jax.tree_util.tree_leaves(self.opt_state)],
            "return_stat": self.return_stat.to_array(),
        }

    def load_extra_state(self, state: dict) -> None:
        self.opt_state = restore_tree(self.opt_state, state["ppo_opt"])
        self.return_stat = RunningStat.from_array(np.asarray(state["return_stat"]))
