"""The console scripts ``bges-train``, ``bges-sweep``, ``bges-eval``, ``bges-plot`` and
``bges-bench``.

Importing bges takes a few tenths of a second, seconds on a busy machine (gymnasium, NumPy,
JAX): this module imports only the standard library before it, so that a Ctrl-C during
those imports ends the command with one line and exit status 130, not a KeyboardInterrupt
traceback. The commands themselves are in :mod:`bges.app.cli`.
"""

from __future__ import annotations

import os
import signal
import sys

NOTHING_DONE = "interrupted before the run started; nothing was written"


class _Interrupts:
    """SIGINT until the command installs its own handler (bges-train's driver does, once Ray
    starts): KeyboardInterrupt as usual, and remembered.

    Remembered because a KeyboardInterrupt raised during an import does not always arrive as
    one: Python drops it when it lands in a callback it runs then (an import lock's weakref
    callback prints "Exception ignored" and goes on), and a C extension's initialisation
    turns it into ``ImportError: initialization failed``. Either way the command stopped (or
    should have) because of the signal, before anything was written.
    """

    def __init__(self) -> None:
        self.seen = False

    def __call__(self, signum, frame):
        self.seen = True
        raise KeyboardInterrupt


def _quiet_dropped_signals(unraisable) -> None:
    """``sys.unraisablehook``: a signal handler's exception (KeyboardInterrupt, the driver's
    start-up stop) that Python dropped inside a callback is not reported as "Exception
    ignored" with a traceback: the handler also records the signal, and the command acts on
    that. Every other unraisable exception is reported as usual."""
    if isinstance(unraisable.exc_value, Exception):
        sys.__unraisablehook__(unraisable)


def _main(prog: str, command: str) -> int:
    interrupts = _Interrupts()
    signal.signal(signal.SIGINT, interrupts)
    sys.unraisablehook = _quiet_dropped_signals
    try:
        from bges.app import cli

        if interrupts.seen:  # dropped inside the imports
            raise KeyboardInterrupt
    except BaseException:
        if not interrupts.seen:
            raise
        print(f"{prog}: {NOTHING_DONE}", file=sys.stderr)
        return 130
    try:
        return getattr(cli, command)()
    except BrokenPipeError:  # the reader left (`bges-train --list-keys | head`): stop quietly
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # no second error when Python flushes stdout
        return 141
    except BaseException as err:  # bges-train reports its own; the others end here
        if not (interrupts.seen or isinstance(err, KeyboardInterrupt)):
            raise
        # bges-train's signals reach this handler only until its driver takes them over
        done = NOTHING_DONE if prog == "bges-train" and interrupts.seen else "interrupted"
        print(f"{prog}: {done}", file=sys.stderr)
        return 130


def train_main() -> int:
    return _main("bges-train", "train_main")


def eval_main() -> int:
    return _main("bges-eval", "eval_main")


def plot_main() -> int:
    return _main("bges-plot", "plot_main")


def sweep_main() -> int:
    return _main("bges-sweep", "sweep_main")


def bench_main() -> int:
    return _main("bges-bench", "bench_main")
