"""The policy-gradient family: JAX learners on the master (TRPO with KL / WD / particle /
no trust region, PPO, BGPG Alg. 5–6, two-policy repulsion Alg. 8), the NumPy Gaussian
policy and the rollout streams the workers run.

Importing this package imports no JAX; the learner modules do.
"""
