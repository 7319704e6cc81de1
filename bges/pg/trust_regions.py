"""Names of the policy-gradient trust regions (kept apart from the JAX learner, so config
validation does not import JAX)."""

TRUST_REGIONS = ("kl", "wd", "wd_particles", "none")
