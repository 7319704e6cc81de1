"""How the driver reaches Ray: a local start on loopback, or joining a cluster at an address.

:func:`connect` joins the cluster at an address (``ray job submit`` sets ``RAY_ADDRESS``) or
starts a local Ray with the CPUs this process may use, on :data:`LOOPBACK_NODE_IP`; before
anything starts, :func:`check_fit` refuses rollout workers that need more CPUs than there are.
Every failure is one line (:class:`ConnectError`).
"""

from __future__ import annotations

import os
import socket
import sys
import tempfile
from contextlib import contextmanager

import ray

from bges.config import Config

__all__ = ["CONNECT_TIMEOUT_S", "LOOPBACK_NODE_IP", "ConnectError", "check_fit", "connect",
           "local_cpus"]  # fmt: skip

# The address every Ray process of a local start uses. Ray 2.x on Linux replaces 127.0.0.1
# given as the node address by the machine's primary address (so its own traffic would
# leave loopback); any other 127.x.y.z is kept and still routes over the loopback device.
LOOPBACK_NODE_IP = "127.0.0.2" if sys.platform.startswith("linux") else "127.0.0.1"
CONNECT_TIMEOUT_S = 10.0  # probe of a cluster address before ray.init


class ConnectError(RuntimeError):
    """The Ray cluster at the given address cannot be reached or refused us (one line)."""


def _probe(address: str) -> None:
    """Fail fast, in one line, when nothing listens at a ``host:port`` GCS address."""
    if address.startswith(("ray://", "http://", "https://")) or address == "auto":
        return  # Ray Client or a discovered local cluster: ray.init reports on its own
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise ConnectError(f"bad Ray address {address!r}; expected HOST:PORT")
    try:
        with socket.create_connection((host, int(port)), timeout=CONNECT_TIMEOUT_S):
            pass
    except OSError as err:
        raise ConnectError(f"cannot reach a Ray cluster at {address}: {err}") from None


class _Held:
    discard = False


@contextmanager
def _held_stderr():
    """Redirect file descriptor 2 to a temporary file inside the block; afterwards write
    what it caught to stderr, unless the block set ``discard``."""
    held = _Held()
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield held
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            if not held.discard:
                tmp.seek(0)
                sys.stderr.write(tmp.read().decode(errors="replace"))
                sys.stderr.flush()


def local_cpus() -> int:
    """The CPUs a local Ray gets: those this process may run on (its affinity mask)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0)) or 1
    return os.cpu_count() or 1


def check_fit(cfg: Config, cpus: float, where: str = "the Ray cluster") -> None:
    """ConnectError (one line) unless all of ``cfg``'s rollout workers can be placed on
    ``cpus`` CPUs: ``num_workers × cpus_per_worker`` (``"auto"`` resolved) must not exceed
    them, or the workers would wait for CPUs that never come."""
    workers = cfg.worker_count(cpus)
    if workers * cfg.cpus_per_worker > cpus + 1e-9:
        fit = int(cpus // cfg.cpus_per_worker)
        fewer = f'num_workers <= {fit} (or "auto") or ' if fit >= 1 else ""
        raise ConnectError(
            f"num_workers = {workers} with cpus_per_worker = {cfg.cpus_per_worker:g} needs "
            f"{workers * cfg.cpus_per_worker:g} CPUs and {where} has {cpus:g}: set "
            f"{fewer}a smaller cpus_per_worker"
        )


def connect(address: str | None, cfg: Config) -> bool:
    """Join a cluster or start a local Ray; returns True when this call started Ray.

    A local Ray gets the CPUs this process may use (:func:`local_cpus`). Before a local
    start, or once joined to a cluster, :func:`check_fit` checks that ``cfg``'s rollout
    workers fit in its CPUs.

    Raises :class:`ConnectError` (one line) when the cluster cannot be reached, refuses the
    connection (e.g. a missing authentication token) or has too few CPUs for the workers
    (then this call leaves Ray as it found it).
    """
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    if ray.is_initialized():
        if address:  # inside a session an unreachable cluster is still an error
            _probe(address)
        check_fit(cfg, ray.cluster_resources().get("CPU", 0.0))
        return False
    address = address or os.environ.get("RAY_ADDRESS")
    if address:
        _join(address)
        try:
            check_fit(cfg, ray.cluster_resources().get("CPU", 0.0), f"the cluster at {address}")
        except ConnectError:
            ray.shutdown()  # disconnects this driver; the cluster runs on
            raise
        return False
    check_fit(cfg, local_cpus(), "this machine")
    try:
        ray.init(
            num_cpus=local_cpus(),
            include_dashboard=False,
            _node_ip_address=LOOPBACK_NODE_IP,
            log_to_driver=False,
            configure_logging=False,
        )
    except BaseException:  # a signal during the start: what did start goes down again
        # (the processes of a start cut short die with this one: Ray starts them fate-sharing)
        if ray.is_initialized():
            ray.shutdown()
        raise
    return True


def _join(address: str) -> None:
    """``ray.init`` to the cluster at ``address``; ConnectError (one line) when it fails."""
    _probe(address)
    # Ray's core prints lines of its own (C-level stderr) for a refused connection: hold
    # them back, and show them only if the connection succeeds
    with _held_stderr() as held:
        try:
            ray.init(address=address, log_to_driver=False, configure_logging=False)
        except Exception as err:  # noqa: BLE001 - Ray raises many kinds; one line is enough
            text = str(err).strip()
            first = text.splitlines()[0] if text else type(err).__name__
            held.discard = True
            raise ConnectError(f"cannot join the Ray cluster at {address}: {first}") from None
