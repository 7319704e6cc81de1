"""The behaviour core (both families): embeddings Φ(τ), random features, ground costs, the
Wasserstein dual (NumPy and JAX; Alg. 1, Lemma C.2), the Fig. 6 divergences and the
regulariser registry."""
