"""Checkpoints without pickle: arrays in ``state.npz``, everything else in ``meta.json``.

A checkpoint is a directory ``checkpoints/ckpt-<iteration>/``. It is written into a
temporary sibling directory and renamed into place, so a reader never sees a half-written
checkpoint. Nested state (the strategy's ``state_dict``) is flattened: each array becomes
an npz entry named by its path (``optimizer/m``) and is referenced from the JSON tree as
``{"__array__": "optimizer/m"}``.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = "bges-checkpoint/1"


class CheckpointError(ValueError):
    """A missing, corrupt or foreign checkpoint."""


def _flatten(value: Any, path: str, arrays: dict[str, np.ndarray]) -> Any:
    if isinstance(value, np.ndarray):
        arrays[path] = value
        return {"__array__": path}
    if isinstance(value, dict):
        return {str(k): _flatten(v, f"{path}/{k}", arrays) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_flatten(v, f"{path}/{i}", arrays) for i, v in enumerate(value)]
    if isinstance(value, np.generic):
        return value.item()
    return value


def _unflatten(value: Any, arrays: Any) -> Any:
    if isinstance(value, dict):
        if set(value) == {"__array__"}:
            return arrays[value["__array__"]]
        return {k: _unflatten(v, arrays) for k, v in value.items()}
    if isinstance(value, list):
        return [_unflatten(v, arrays) for v in value]
    return value


def checkpoint_dir(run_dir: Path, iteration: int) -> Path:
    return Path(run_dir) / "checkpoints" / f"ckpt-{iteration:06d}"


def best_dir(run_dir: Path) -> Path:
    """Where the policy with the best eval return so far is written."""
    return Path(run_dir) / "checkpoints" / "best"


def best_checkpoint(run_dir: Path) -> Path:
    """The run's best policy as a reader should load it (``bges-eval --best``): its
    :func:`best_dir`, or the complete copy a writer killed mid-write left aside."""
    return _resolve(best_dir(run_dir))


def _aside(final: Path) -> Path | None:
    """The complete copy of ``final`` that a writer moved aside (``.old-*/<name>``) and was
    killed before it renamed the new one into place; the newest, or None."""
    copies = [p.parent for p in final.parent.glob(f".old-*/{final.name}/meta.json")]
    return max(copies, key=lambda p: p.stat().st_mtime_ns) if copies else None


def _resolve(final: Path) -> Path:
    """``final`` if complete, else the copy moved aside by a writer killed between its two
    renames (a reader never sees a checkpoint vanish), else ``final``."""
    if (final / "meta.json").is_file():
        return final
    return _aside(final) or final


def _tidy(folder: Path, final: Path) -> None:
    """Before a write: put back ``final`` if a killed writer left it aside, and remove what
    killed writers left (``.tmp-*`` half-written, ``.old-*`` superseded). One writer per run
    directory (the driver), so nothing here is another writer's."""
    if not (final / "meta.json").is_file() and not final.exists():
        copy = _aside(final)
        if copy is not None:
            os.replace(copy, final)
    for leftover in [*folder.glob(".tmp-*"), *folder.glob(".old-*")]:
        shutil.rmtree(leftover, ignore_errors=True)


def _fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write(final: Path, iteration: int, state: dict, meta: dict) -> Path:
    """Write a checkpoint directory into a temporary sibling, then rename it into place.

    A reader sees the old directory or the new one: when ``final`` exists it is renamed
    aside first and removed only once the new one is in place; a writer killed between the
    two renames leaves the old one aside, where readers find it (:func:`_resolve`) and the
    next write puts it back. Files and the folder are fsynced before and after the renames.
    """
    final.parent.mkdir(parents=True, exist_ok=True)
    _tidy(final.parent, final)
    tmp = Path(tempfile.mkdtemp(prefix=".tmp-", dir=final.parent))
    try:
        arrays: dict[str, np.ndarray] = {}
        tree = _flatten(state, "state", arrays)
        with open(tmp / "state.npz", "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        doc = {"format": FORMAT, "iteration": iteration, "meta": meta, "state": tree}
        with open(tmp / "meta.json", "w") as f:
            json.dump(doc, f, indent=1)
            f.flush()
            os.fsync(f.fileno())
        _fsync_dir(tmp)
        old = None
        if final.exists():  # same iteration written again (e.g. final == periodic), or best
            old = Path(tempfile.mkdtemp(prefix=".old-", dir=final.parent))
            os.replace(final, old / final.name)
        os.replace(tmp, final)
        _fsync_dir(final.parent)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


def save_checkpoint(run_dir: Path, iteration: int, state: dict, meta: dict) -> Path:
    """Atomically write ``state`` (nested arrays/values) and ``meta`` (JSON) for an iteration."""
    return _write(checkpoint_dir(run_dir, iteration), iteration, state, meta)


def save_best(run_dir: Path, iteration: int, policy: dict, eval_return: float, meta: dict) -> Path:
    """Atomically keep ``policy`` (``theta`` (P,) and packed ``obs_stat``) as the run's best:
    the unperturbed policy of ``iteration``, whose eval return was ``eval_return``."""
    state = {**policy, "eval_return": float(eval_return)}
    return _write(best_dir(run_dir), iteration, state, meta)


def latest_checkpoint(run_dir: Path) -> Path:
    """The newest complete checkpoint of a run; ``CheckpointError`` when the run directory
    does not exist or has none."""
    if not Path(run_dir).is_dir():
        raise CheckpointError(f"run directory {run_dir} does not exist")
    folder = Path(run_dir) / "checkpoints"
    found = sorted(p for p in folder.glob("ckpt-*") if (p / "meta.json").is_file())
    if not found:
        raise CheckpointError(f"no checkpoint in {folder}")
    return found[-1]


def load_checkpoint(path: Path) -> tuple[int, dict, dict]:
    """(iteration, state, meta) of a checkpoint directory; clear errors for bad ones."""
    path = Path(path)
    try:
        with open(path / "meta.json") as f:
            doc = json.load(f)
    except FileNotFoundError:
        raise CheckpointError(f"{path} is not a checkpoint (no meta.json)") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise CheckpointError(f"corrupt checkpoint {path}: meta.json: {err}") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a {FORMAT} checkpoint")
    try:
        with np.load(path / "state.npz", allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as err:
        raise CheckpointError(f"corrupt checkpoint {path}: state.npz: {err}") from None
    try:
        state = _unflatten(doc["state"], arrays)
        return int(doc["iteration"]), state, doc["meta"]
    except (KeyError, TypeError, ValueError) as err:
        raise CheckpointError(f"corrupt checkpoint {path}: {err}") from None
