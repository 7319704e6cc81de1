"""One BGPG update of the same Hopper batch with β = −1 and β = 0, per embedding.

Trains ``hopper-bgpg`` (seed 0) for ``--warmup`` iterations in one process, collects one
more batch, and applies the update to it from the same state with β = −1 (the trust
region) and β = 0 (the surrogate alone). Prints, per embedding, the change of the policy's
log-std (one value per action dimension), the KL(π_old ‖ π_new) and the WD estimate: what
the behaviour term does to the policy's spread in a single step.

Then, for the on-policy estimator, the effective sample size 1 / Σ w_j² of the pieces'
self-normalised importance weights w_j (``BGPG.piece_weights``) when the log-std is shifted by
δ, at π_old's mean and at the mean after the β = 0 update: whether a wider policy evens out
the weights once the mean has moved, which is how attraction (β < 0) can pay for the
surrogate's step by raising the spread.

Usage: ``python experiments/bgpg_one_update.py [--warmup 3]``
"""

from __future__ import annotations

import argparse

import numpy as np

from bges.algorithms import make_algorithm
from bges.config import build_config
from bges.envs.make import run_env
from bges.pg.bgpg import _padded
from bges.pg.learner import to_jax
from bges.pg.streams import collect_ask

DELTAS = (-0.1, -0.05, -0.025, 0.0, 0.025, 0.05, 0.1)


def warmed_up(embedding: str, warmup: int):
    """(learner after ``warmup`` iterations, the next ask, its results, the config's sets)."""
    sets = [f"bgpg_embedding={embedding}"]
    base, _ = make_algorithm(build_config("hopper-bgpg", sets))
    env = run_env(base.cfg)
    for _ in range(warmup):
        ask = base.ask()
        base.tell(ask, collect_ask(env, ask, base.cfg.horizon))
    ask = base.ask()
    return base, ask, collect_ask(env, ask, base.cfg.horizon), sets


def updated(base, ask, res, sets: list[str], beta: float):
    """A copy of ``base`` (state and rng) after its update of (ask, res) with ``beta``."""
    learner, _ = make_algorithm(build_config("hopper-bgpg", [*sets, f"beta={beta}"]))
    learner.load_state_dict(base.state_dict())
    learner.rng.bit_generator.state = base.rng.bit_generator.state
    return learner, learner.tell(ask, res)


def one_update(embedding: str, warmup: int) -> dict[float, tuple[np.ndarray, float, float]]:
    base, ask, res, sets = warmed_up(embedding, warmup)
    out = {}
    for beta in (-1.0, 0.0):
        learner, info = updated(base, ask, res, sets, beta)
        dlog_std = np.array(learner.policy["log_std"]) - base.policy["log_std"]
        out[beta] = (dlog_std, info.kl, info.wd)
    return out


def weight_spread(warmup: int) -> tuple[int, dict[str, list[float]]]:
    """(number of pieces M, ESS of the on-policy piece weights at log-std + δ for δ in DELTAS,
    with the mean of π_old ("old") and with the mean after the β = 0 update ("moved"))."""
    base, ask, res, sets = warmed_up("on_policy", warmup)
    moved, _ = updated(base, ask, res, sets, 0.0)
    batch, _ = base.batch(ask, res)  # logp_old of π_old, and the pieces of this batch
    _, y_mask = _padded(base._pieces)
    log_std = base.policy["log_std"]
    out = {}
    for name, params in (("old", base.policy), ("moved", moved.policy)):
        ess = []
        for delta in DELTAS:
            theta = to_jax({**params, "log_std": log_std + delta})
            w = np.asarray(base.piece_weights(theta, batch, y_mask), np.float64)
            ess.append(float(1.0 / np.sum(w**2)))
        out[name] = ess
    return base._pieces.shape[0], out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--warmup", type=int, default=3)
    args = parser.parse_args()
    for embedding in ("on_policy", "off_policy"):
        for beta, (dlog_std, kl, wd) in one_update(embedding, args.warmup).items():
            print(f"{embedding} beta={beta:+g}: d log_std {np.round(dlog_std, 4).tolist()} "
                  f"KL {kl:.4f} WD {wd:.4f}")  # fmt: skip
    pieces, spread = weight_spread(args.warmup)
    print(f"on_policy piece weights, ESS of {pieces} pieces at log_std + delta "
          f"for delta {list(DELTAS)}:")  # fmt: skip
    for name in ("old", "moved"):
        print(f"  {name} mean: {np.round(spread[name], 2).tolist()}")


if __name__ == "__main__":
    main()
