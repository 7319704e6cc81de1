"""The ES family: BGES and ES as an ask/tell strategy (Alg. 7), the shared noise table,
deterministic policies over a flat θ and their rollouts. NumPy only.

The estimator pieces of 0.2's ``bges.es`` module are re-exported here.
"""

from bges.es.estimator import SHAPINGS, antithetic_gradient, bges_fitness, centered_ranks

__all__ = ["SHAPINGS", "antithetic_gradient", "bges_fitness", "centered_ranks"]
