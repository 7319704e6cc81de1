"""Names of the policy-gradient trust regions (:mod:`bges.pg.settings` declares them, with
the rest of the family's settings, apart from the JAX learner)."""

from bges.pg.settings import TRUST_REGIONS

__all__ = ["TRUST_REGIONS"]
