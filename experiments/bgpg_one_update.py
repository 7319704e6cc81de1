"""One BGPG update of the same Hopper batch with β = −1 and β = 0, per embedding.

Trains ``hopper-bgpg`` (seed 0) for ``--warmup`` iterations in one process, collects one
more batch, and applies the update to it from the same state with β = −1 (the trust
region) and β = 0 (the surrogate alone). Prints, per embedding, the change of the policy's
log-std (one value per action dimension), the KL(π_old ‖ π_new) and the WD estimate: what
the behaviour term does to the policy's spread in a single step.

Usage: ``python experiments/bgpg_one_update.py [--warmup 3]``
"""

from __future__ import annotations

import argparse

import numpy as np

from bges.algorithms import make_algorithm
from bges.config import build_config
from bges.rollout import run_env
from bges.streams import collect_ask


def one_update(embedding: str, warmup: int) -> dict[float, tuple[np.ndarray, float, float]]:
    sets = [f"bgpg_embedding={embedding}"]
    base, _ = make_algorithm(build_config("hopper-bgpg", sets))
    env = run_env(base.cfg)
    for _ in range(warmup):
        ask = base.ask()
        base.tell(ask, collect_ask(env, ask, base.cfg.horizon))
    ask = base.ask()
    res = collect_ask(env, ask, base.cfg.horizon)
    out = {}
    for beta in (-1.0, 0.0):
        learner, _ = make_algorithm(build_config("hopper-bgpg", [*sets, f"beta={beta}"]))
        learner.load_state_dict(base.state_dict())
        learner.rng.bit_generator.state = base.rng.bit_generator.state
        before = np.array(learner.policy["log_std"])
        info = learner.tell(ask, res)
        out[beta] = (np.array(learner.policy["log_std"]) - before, info.kl, info.wd)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--warmup", type=int, default=3)
    args = parser.parse_args()
    for embedding in ("on_policy", "off_policy"):
        for beta, (dlog_std, kl, wd) in one_update(embedding, args.warmup).items():
            print(f"{embedding} beta={beta:+g}: d log_std {np.round(dlog_std, 4).tolist()} "
                  f"KL {kl:.4f} WD {wd:.4f}")  # fmt: skip


if __name__ == "__main__":
    main()
