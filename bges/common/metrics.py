"""Run-directory outputs: ``metrics.parquet``, ``embeddings.parquet/`` and TensorBoard events.

- ``metrics.parquet``: one row per iteration, the columns of :data:`METRIC_COLUMNS`
  (:mod:`bges.common.records` documents each); rewritten atomically (temp file + rename) after
  every iteration, so it is always a complete, readable file.
- ``embeddings.parquet/``: a Parquet dataset directory with one part file per iteration
  (``pyarrow.parquet.read_table("embeddings.parquet")`` reads it as one table), columns
  ``iteration``, ``kind`` (``"+"``, ``"-"`` or ``"center"``), ``pair``, ``reward``,
  ``embedding`` (list<float32>). Not written when the config has ``save_embeddings = false``.
- ``tb/``: TensorBoard event files, one scalar per metrics column against timesteps,
  written with TensorBoard's framework-free ``tensorboard.summary.Writer``; with
  ``video_every`` also the videos, as animated GIFs in its image panel (tag ``video``).

Iterations are numbered from 1 (:mod:`bges.common.records`). On resume from ``ckpt-N`` everything
after iteration N is dropped first and the TensorBoard events are written again from the
kept rows, so the outputs of a resumed run equal those of an uninterrupted one and every
step appears once.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from tensorboard.summary import Writer

from bges.common.records import METRIC_COLUMNS, IterationResult, ServiceStats

__all__ = ["METRIC_COLUMNS", "RunLog", "metrics_row", "read_embeddings", "read_metrics"]

# columns that are not a TensorBoard scalar: the index and the x-axis
_NOT_SCALARS = ("iteration", "timesteps_total")


def metrics_row(result: IterationResult, service: ServiceStats) -> dict:
    """One ``metrics.parquet`` row: the fields of both records, in column order."""
    return {**dataclasses.asdict(result), **dataclasses.asdict(service)}


def read_metrics(run_dir: Path) -> dict[str, np.ndarray]:
    """The columns of a run's ``metrics.parquet`` as arrays."""
    table = pq.read_table(Path(run_dir) / "metrics.parquet")
    return {name: table.column(name).to_numpy() for name in table.column_names}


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
    """Writes the per-iteration outputs of one run directory.

    ``resume_iteration``: the iteration of the checkpoint a resumed run continues from
    (rows after it are dropped); None for a new run.
    """

    def __init__(
        self, run_dir: Path, resume_iteration: int | None = None, save_embeddings: bool = True
    ):
        self.run_dir = Path(run_dir)
        self.metrics_path = self.run_dir / "metrics.parquet"
        self.emb_dir = self.run_dir / "embeddings.parquet"
        self.tb_dir = self.run_dir / "tb"
        self.save_embeddings = save_embeddings
        self.rows: list[dict] = []
        self.tb: Writer | None = None
        if resume_iteration is not None:
            self.truncate(resume_iteration)

    def truncate(self, iteration: int) -> None:
        """Keep only iterations ≤ ``iteration`` (those a checkpoint of it includes)."""
        if self.metrics_path.exists():
            table = pq.read_table(self.metrics_path)
            self.rows = [r for r in table.to_pylist() if r["iteration"] <= iteration]
        for part in self.emb_dir.glob("part-*.parquet"):
            if int(part.stem.split("-")[1]) > iteration:
                part.unlink()
        if self.tb is not None:
            self.tb.close()
        shutil.rmtree(self.tb_dir, ignore_errors=True)
        self.tb = None
        self._write_metrics()
        for row in self.rows:  # TensorBoard again, each kept step once
            self._scalars(row)

    def log(self, row: dict, embeddings: dict | None = None) -> None:
        """Append one iteration: ``row`` (:func:`metrics_row`); ``embeddings`` its Φ(τ)'s."""
        self.rows.append({k: row[k] for k in METRIC_COLUMNS})
        self._write_metrics()
        self._scalars(row)
        if embeddings is not None and self.save_embeddings:
            self._write_embeddings(int(row["iteration"]), embeddings)

    def _write_metrics(self) -> None:
        if not self.rows:
            return
        tmp = self.metrics_path.with_suffix(".parquet.tmp")
        pq.write_table(pa.Table.from_pylist(self.rows), tmp)
        os.replace(tmp, self.metrics_path)

    def _scalars(self, row: dict) -> None:
        if self.tb is None:
            self.tb = Writer(str(self.tb_dir))
        step = int(row["timesteps_total"])
        for key in METRIC_COLUMNS:
            if key not in _NOT_SCALARS and row.get(key) is not None:
                self.tb.add_scalar(key, float(row[key]), step)
        self.tb.flush()

    def _write_embeddings(self, iteration: int, emb: dict) -> None:
        """``emb``: ``embeddings`` (pairs, 2, k), ``returns`` (pairs, 2), ``eval_*``
        (:meth:`bges.es.strategy.Results.embeddings_to_save`)."""
        self.emb_dir.mkdir(parents=True, exist_ok=True)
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
                    [emb["returns"][:, 0], emb["returns"][:, 1], emb["eval_returns"]]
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

    def video(self, step: int, gif: bytes, size: tuple[int, int]) -> None:
        """One video (an animated GIF, ``size`` = (height, width)) at ``step`` timesteps, in
        TensorBoard's image panel beside the scalars (tag ``video``)."""
        from tensorboard.compat.proto import event_pb2, summary_pb2
        from tensorboard.summary.writer.event_file_writer import EventFileWriter

        image = summary_pb2.Summary.Image(
            height=size[0], width=size[1], colorspace=3, encoded_image_string=gif
        )
        summary = summary_pb2.Summary(value=[summary_pb2.Summary.Value(tag="video", image=image)])
        writer = EventFileWriter(str(self.tb_dir), filename_suffix=".video")
        writer.add_event(event_pb2.Event(wall_time=time.time(), step=step, summary=summary))
        writer.close()

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()
            self.tb = None
