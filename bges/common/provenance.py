"""What a run's numbers depend on besides its config: the CPU, the BLAS kernel and the
package versions (``summary.json``'s ``platform``).

Runs are bit for bit the same on one machine type; another CPU's BLAS and XLA kernels round
float32 sums differently in the last bits (≈ 1e-7 relative), which a chaotic rollout
amplifies, so two results that differ are first compared here.
"""

from __future__ import annotations

import platform
from importlib import metadata
from pathlib import Path

from threadpoolctl import threadpool_info

__all__ = ["PACKAGES", "platform_summary"]

#: the packages whose versions a run records
PACKAGES = ("bges", "numpy", "jax", "jaxlib", "mujoco", "gymnasium", "ray", "optax", "pyarrow")


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def platform_summary() -> dict:
    """{"cpu", "machine", "python", "blas": [{"library", "api", "architecture"}], "packages"}
    of this process."""
    blas = [
        {"library": i.get("internal_api"), "version": i.get("version"),
         "architecture": i.get("architecture")}
        for i in threadpool_info() if i.get("user_api") == "blas"
    ]  # fmt: skip
    return {
        "cpu": _cpu_model(),
        "machine": platform.machine(),
        "python": platform.python_version(),
        "blas": blas,
        "packages": {name: _version(name) for name in PACKAGES},
    }
