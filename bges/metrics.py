"""Run-directory outputs: ``metrics.parquet``, ``embeddings.parquet/`` and TensorBoard events.

- ``metrics.parquet``: one row per iteration; rewritten atomically (temp file + rename)
  after every iteration, so it is always a complete, readable file.
- ``embeddings.parquet/``: a Parquet dataset directory with one part file per iteration
  (``pyarrow.parquet.read_table("embeddings.parquet")`` reads it as one table), columns
  ``iteration``, ``kind`` (``"+"``, ``"-"`` or ``"center"``), ``pair``, ``reward``,
  ``embedding`` (list<float32>). Not written when the config has ``save_embeddings = false``.
- ``tb/``: TensorBoard event files written with tensorboard's own event writer.

On resume everything past the checkpoint's iteration is dropped first, so the outputs of
a resumed run equal those of an uninterrupted one.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from tensorboard.compat.proto import event_pb2, summary_pb2
from tensorboard.summary.writer.event_file_writer import EventFileWriter

METRIC_COLUMNS = (
    "iteration",
    "timesteps_total",
    "eval_return",
    "reward_mean",
    "reward_max",
    "wd_mean",
    "wd_estimate",
    "grad_norm",
    "beta",
    "wd_flat",
    "steps_per_s",
    "wall_s",
    "iteration_s",
    "rollout_s",
    "update_s",
    "dropped_pairs",
    "worker_failures",
)


def read_embeddings(run_dir: Path) -> dict[str, np.ndarray]:
    """All rollouts of a run's ``embeddings.parquet/``, in file order (iteration, then +, −, θ_t).

    Returns a dict of arrays: ``iteration`` (N,) int64, ``kind`` (N,) str (``"+"``, ``"-"``,
    ``"center"``), ``pair`` (N,) int64 (−1 for θ_t), ``reward`` (N,) float64 and ``embedding``
    (N, k) float32, the Φ(τ) the master saw. Raises FileNotFoundError when the run did not
    save embeddings.
    """
    path = Path(run_dir) / "embeddings.parquet"
    if not path.exists():
        raise FileNotFoundError(f"{path} not found (run made with save_embeddings = false?)")
    table = pq.read_table(path)
    emb = table.column("embedding").combine_chunks()
    n = len(emb)
    values = emb.flatten().to_numpy().astype(np.float32, copy=False)
    return {
        "iteration": table.column("iteration").to_numpy(),
        "kind": np.asarray(table.column("kind").to_pylist()),
        "pair": table.column("pair").to_numpy(),
        "reward": table.column("reward").to_numpy(),
        "embedding": values.reshape(n, -1) if n else values.reshape(0, 0),
    }


class RunLog:
    """Writes the per-iteration outputs of one run directory."""

    def __init__(
        self, run_dir: Path, resume_iteration: int | None = None, save_embeddings: bool = True
    ):
        self.run_dir = Path(run_dir)
        self.metrics_path = self.run_dir / "metrics.parquet"
        self.emb_dir = self.run_dir / "embeddings.parquet"
        if save_embeddings:
            self.emb_dir.mkdir(parents=True, exist_ok=True)
        self.rows: list[dict] = []
        if resume_iteration is not None:
            self._truncate(resume_iteration)
        self.tb = EventFileWriter(str(self.run_dir / "tb"), flush_secs=5)

    def _truncate(self, iteration: int) -> None:
        """Keep only iterations < ``iteration`` (those the checkpoint already includes)."""
        if self.metrics_path.exists():
            table = pq.read_table(self.metrics_path)
            self.rows = [r for r in table.to_pylist() if r["iteration"] < iteration]
        for part in self.emb_dir.glob("part-*.parquet"):
            if int(part.stem.split("-")[1]) >= iteration:
                part.unlink()

    def log(self, row: dict, embeddings: dict | None = None) -> None:
        """Append one iteration: ``row`` has the METRIC_COLUMNS; ``embeddings`` its Φ(τ)'s."""
        self.rows.append({k: row[k] for k in METRIC_COLUMNS})
        tmp = self.metrics_path.with_suffix(".parquet.tmp")
        pq.write_table(pa.Table.from_pylist(self.rows), tmp)
        os.replace(tmp, self.metrics_path)
        step = int(row["timesteps_total"])
        for key in METRIC_COLUMNS[2:]:
            self._scalar(key, float(row[key]), step)
        if embeddings is not None:
            self._write_embeddings(int(row["iteration"]), embeddings)

    def _scalar(self, tag: str, value: float, step: int) -> None:
        summary = summary_pb2.Summary(
            value=[summary_pb2.Summary.Value(tag=tag, simple_value=value)]
        )
        self.tb.add_event(event_pb2.Event(wall_time=time.time(), step=step, summary=summary))

    def _write_embeddings(self, iteration: int, emb: dict) -> None:
        """``emb``: ``embeddings`` (pairs, 2, k), ``rewards`` (pairs, 2), ``eval_*``."""
        pairs = emb["embeddings"].shape[0]
        vectors = [*emb["embeddings"][:, 0], *emb["embeddings"][:, 1], *emb["eval_embeddings"]]
        n_eval = emb["eval_embeddings"].shape[0]
        table = pa.table(
            {
                "iteration": np.full(len(vectors), iteration, dtype=np.int64),
                "kind": ["+"] * pairs + ["-"] * pairs + ["center"] * n_eval,
                "pair": np.concatenate(
                    [np.arange(pairs), np.arange(pairs), -np.ones(n_eval)]
                ).astype(np.int64),
                "reward": np.concatenate(
                    [emb["rewards"][:, 0], emb["rewards"][:, 1], emb["eval_rewards"]]
                ),
                "embedding": pa.array(
                    [v.astype(np.float32) for v in vectors], type=pa.list_(pa.float32())
                ),
            }
        )
        part = self.emb_dir / f"part-{iteration:06d}.parquet"
        tmp = self.emb_dir / f".{part.name}.tmp"  # dot files are not read as data
        pq.write_table(table, tmp)
        os.replace(tmp, part)

    def close(self) -> None:
        self.tb.flush()
        self.tb.close()
