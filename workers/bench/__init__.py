"""The benchmarks of ``bges-bench``, in one place: ``core`` (:mod:`workers.bench.core`: the
BGES master's update on one core, no Ray), ``wd-trust`` (:mod:`workers.bench.wd_trust`: the
WD trust region's estimators on one core), ``fit`` (:mod:`workers.bench.fit`: the dual
update in NumPy against a compiled loop, one core), ``service`` and ``pg``
(:mod:`workers.bench.service`: whole iterations on the local Ray) and ``scale``
(:mod:`workers.bench.scale`: 2–64 simulated workers over ``bges/Sleep-v0``). Speed is
measured here, never by timed tests; results/performance.md quotes them.
"""
