"""How many CPU threads the JAX learner's XLA runtime uses.

XLA's CPU client sizes its thread pool from the process's CPU affinity when the backend
starts, and offers no other knob (``XLA_FLAGS`` intra-op settings do not reach the pool). A
policy-gradient update is a long chain of small operations (T = 100 alternating steps on a
few thousand numbers each), where handing work between threads can cost more than it saves
(results/performance.md has the measurements). :func:`limit_cpu_threads` narrows the affinity
for the moment the backend starts, then restores it, so the process may still run on any core.
"""

from __future__ import annotations

import os

__all__ = ["limit_cpu_threads"]


def limit_cpu_threads(threads: int) -> bool:
    """Start JAX's backend with a pool of ``threads`` CPU threads (0: one per allowed core).

    Returns whether the limit was applied: not when ``threads`` is 0 or not below the
    allowed cores, when the platform has no affinity API, or when the backend had already
    started (its pool is fixed by then).
    """
    import jax
    from jax._src import xla_bridge

    if xla_bridge.backends_are_initialized() or not hasattr(os, "sched_setaffinity"):
        return False
    allowed = os.sched_getaffinity(0)
    if threads <= 0 or threads >= len(allowed):
        return False
    os.sched_setaffinity(0, set(sorted(allowed)[:threads]))
    try:
        jax.devices()  # starts the backend: its thread pool takes the narrowed affinity
    finally:
        os.sched_setaffinity(0, allowed)
    return True
