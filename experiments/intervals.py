"""Markdown table of a comparison across seeds with intervals (the rliable protocol, Agarwal
et al. 2021): per env and variant the interquartile mean of the runs' returns with a 95 %
percentile-bootstrap interval, the ratio of IQMs to the reference variant's, and the
probability of improvement P(X > Y) over the reference with its own 95 % interval; for
policy-gradient runs also the step each variant took (the median over its runs of the median
KL(π_old ‖ π_new) per iteration) and the range of the final entropies.

A run's return is the mean ``reward_mean`` (training episodes) of its last ``rewards``
iterations (:func:`seed_table.final`). Runs are named ``<env>-<variant>-s<seed>``; a seed
whose run is not there is left out, and the table says how many runs each row has. The
bootstrap draws from a generator seeded with 0 (the table is the same at every rebuild).

Usage: ``python experiments/intervals.py RUN_DIR ... --reference kl [--rewards 50]``
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import numpy as np
from scipy import stats
from seed_table import final

from bges.common.metrics import read_metrics

RESAMPLES = 10_000


def iqm(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """The interquartile mean: the mean of the middle half (25 % trimmed from each end)."""
    return stats.trim_mean(x, 0.25, axis=axis)


def iqm_interval(x: np.ndarray) -> tuple[float, float]:
    """95 % percentile-bootstrap interval of the IQM of ``x`` (n,)."""
    if len(x) < 2 or np.ptp(x) == 0:
        return float(iqm(x)), float(iqm(x))
    res = stats.bootstrap((x,), iqm, n_resamples=RESAMPLES, method="percentile",
                          random_state=np.random.default_rng(0))  # fmt: skip
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def prob_improvement(x: np.ndarray, y: np.ndarray, axis: int = -1) -> np.ndarray:
    """P(X > Y) + ½ P(X = Y) over every pair of a run of X (n,) and a run of Y (m,)."""
    x, y = np.moveaxis(x, axis, -1), np.moveaxis(y, axis, -1)
    gt = x[..., :, None] > y[..., None, :]
    eq = x[..., :, None] == y[..., None, :]
    return np.mean(gt + 0.5 * eq, axis=(-2, -1))


def prob_interval(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """95 % percentile-bootstrap interval of :func:`prob_improvement`, X and Y resampled
    independently."""
    if len(x) < 2 or len(y) < 2:
        p = float(prob_improvement(x, y))
        return p, p
    res = stats.bootstrap((x, y), prob_improvement, n_resamples=RESAMPLES, paired=False,
                          method="percentile", random_state=np.random.default_rng(0))  # fmt: skip
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def _group(run_dirs: list[str]) -> dict[tuple[str, str], dict[int, Path]]:
    """{(env, variant): {seed: run directory}}, in the order the runs come."""
    out: dict[tuple[str, str], dict[int, Path]] = {}
    for d in run_dirs:
        match = re.fullmatch(r"([^-]+)-(.+)-s(\d+)", Path(d).name)
        if not match:
            raise ValueError(f"{d}: not named <env>-<variant>-s<seed>")
        out.setdefault((match.group(1), match.group(2)), {})[int(match.group(3))] = Path(d)
    return out


def returns(run_dirs: list[str], rewards: int) -> dict[tuple[str, str], dict[int, float]]:
    """{(env, variant): {seed: return}} of the runs."""
    return {k: {s: final(d, rewards)[0] for s, d in runs.items()}
            for k, runs in _group(run_dirs).items()}  # fmt: skip


def _steps(runs: dict[int, Path]) -> list[str]:
    """The median KL per iteration (median over runs) and the final entropies' range, or
    blanks for runs without those columns."""
    kls, entropies = [], []
    for d in runs.values():
        m = read_metrics(d)
        kl = [v for v in m.get("kl", []) if v is not None]
        entropy = [v for v in m.get("entropy", []) if v is not None]
        if kl and entropy:
            kls.append(np.median(kl))
            entropies.append(entropy[-1])
    if not kls:
        return ["", ""]
    return [f"{np.median(kls):.4f}", f"{min(entropies):.1f} to {max(entropies):.1f}"]


def table(run_dirs: list[str], reference: str, rewards: int = 50, labels=None) -> str:
    """One row per (env, variant), in the order the runs come; ``labels`` {variant: text}."""
    data = returns(run_dirs, rewards)
    labels = labels or {}
    ref_label = labels.get(reference, reference)
    head = ["env", "variant", "runs", "IQM [95 % CI]", f"IQM / {ref_label}'s",
            f"P(> {ref_label}) [95 % CI]", "KL per iteration", "final entropy"]  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    dirs = _group(run_dirs)
    for (env, variant), runs in data.items():
        x = np.array([runs[s] for s in sorted(runs)])
        lo, hi = iqm_interval(x)
        cells = [env, labels.get(variant, variant), str(len(x)),
                 f"{iqm(x):.0f} [{lo:.0f}, {hi:.0f}]"]  # fmt: skip
        ref = data.get((env, reference))
        if ref is None or variant == reference:
            cells += ["", ""]
        else:
            y = np.array([ref[s] for s in sorted(ref)])
            p_lo, p_hi = prob_interval(x, y)
            cells += [
                f"{iqm(x) / iqm(y):.2f}",
                f"{prob_improvement(x, y):.2f} [{p_lo:.2f}, {p_hi:.2f}]",
            ]
        cells += _steps(dirs[(env, variant)])
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dirs", nargs="+")
    parser.add_argument("--reference", required=True, help="the variant to compare against")
    parser.add_argument("--rewards", type=int, default=50, metavar="N")
    args = parser.parse_args()
    try:
        print(table(args.run_dirs, args.reference, args.rewards), end="")
    except (OSError, ValueError) as err:
        parser.error(str(err))


if __name__ == "__main__":
    main()
