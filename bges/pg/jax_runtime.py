"""How the policy-gradient learner's JAX runtime starts: its CPU threads and its persistent
compilation cache (:func:`setup_jax`, called where the master makes the learner).

XLA's CPU client sizes its thread pool from the process's CPU affinity when the backend
starts, and offers no other knob (``XLA_FLAGS`` intra-op settings do not reach the pool). A
policy-gradient update is a long chain of small operations (T = 100 alternating steps on a
few thousand numbers each), where handing work between threads can cost more than it saves
(results/performance.md has the measurements). :func:`limit_cpu_threads` narrows the affinity
for the moment the backend starts, then restores it, so the process may still run on any core.

The learner's first update compiles its functions (TRPO's natural step, the WD update: tens
of seconds on 2 cores). :func:`use_compilation_cache` keeps the compiled programs in JAX's
persistent cache (:func:`cache_dir`), so a later run with the same shapes and settings loads
them instead; the results are the same bit for bit (the same program runs).
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["cache_dir", "limit_cpu_threads", "setup_jax", "use_compilation_cache"]

CACHE_MAX_BYTES = 2**30  # the compilation cache's bound (a TRPO learner's programs: < 1 MB)


def setup_jax(cfg) -> None:
    """Start JAX for the learner of ``cfg``: ``learner_threads`` CPU threads, and the
    compilation cache if ``jax_cache``."""
    limit_cpu_threads(cfg.learner_threads)
    use_compilation_cache(cfg.jax_cache)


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


def cache_dir() -> Path:
    """Where the compiled programs are kept: ``$XDG_CACHE_HOME/bges/jax``, by default
    ``~/.cache/bges/jax``."""
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "bges" / "jax"


def use_compilation_cache(on: bool) -> None:
    """Read and write JAX's persistent compilation cache in :func:`cache_dir` (``on``), or
    neither (``off``: the process compiles everything itself).

    Every program is kept, however fast it compiled (a learner has a dozen small ones besides
    its few large ones), up to :data:`CACHE_MAX_BYTES` in all. JAX opens the cache at the
    process's first compilation after this and decides there whether it is on; a directory
    set before (``JAX_COMPILATION_CACHE_DIR``, an earlier call) stays.
    """
    import jax

    if not on:
        jax.config.update("jax_enable_compilation_cache", False)
        return
    jax.config.update("jax_enable_compilation_cache", True)
    if jax.config.jax_compilation_cache_dir is None:
        jax.config.update("jax_compilation_cache_dir", str(cache_dir()))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    # a size bound turns on JAX's eviction of the least recently used programs and its
    # file lock, so runs in parallel do not read each other's half-written entries
    jax.config.update("jax_compilation_cache_max_size", CACHE_MAX_BYTES)
