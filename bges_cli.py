"""The console scripts ``bges-train``, ``bges-eval``, ``bges-plot`` and ``bges-bench``.

Importing bges takes a few tenths of a second, seconds on a busy machine (gymnasium, NumPy,
JAX): this module imports only the standard library before it, so that a Ctrl-C during
those imports ends the command with one line and exit status 130, not a KeyboardInterrupt
traceback. The commands themselves are in :mod:`bges.app.cli`.
"""

from __future__ import annotations

import sys

NOTHING_DONE = "interrupted before the run started; nothing was written"


def _main(prog: str, command: str) -> int:
    try:
        from bges.app import cli
    except KeyboardInterrupt:
        print(f"{prog}: {NOTHING_DONE}", file=sys.stderr)
        return 130
    try:
        return getattr(cli, command)()
    except KeyboardInterrupt:  # bges-train handles its own; the others end here
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130


def train_main() -> int:
    return _main("bges-train", "train_main")


def eval_main() -> int:
    return _main("bges-eval", "eval_main")


def plot_main() -> int:
    return _main("bges-plot", "plot_main")


def bench_main() -> int:
    return _main("bges-bench", "bench_main")
