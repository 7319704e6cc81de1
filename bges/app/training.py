"""Training as a library call: ``bges.train(config, run_dir)`` is what ``bges-train`` runs.

:func:`prepare` checks everything that can be checked before Ray starts — the config, the
env (registered, continuous actions), the run directory, the expert and ``init`` files,
the checkpoint of a resumed run — and raises :class:`~bges.config.ConfigError` (one line)
on bad input, before anything is created or changed. :func:`train` then hands the run to
the Ray driver (:func:`workers.driver.train`), imported only at that point.
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bges.behavior.embeddings import get_embedding
from bges.common.checkpoint import CheckpointError, latest_checkpoint, load_checkpoint
from bges.config import (
    Config,
    ConfigError,
    build_config,
    from_mapping,
    parse_set,
    reject_unread,
    resolve,
    resolve_expert_path,
    resumable_keys,
    settings_of,
    stored_config,
    validate,
)

__all__ = ["RunPlan", "load_expert", "prepare", "train"]


@dataclass
class RunPlan:
    """A checked run: its config and directory, and what it starts from."""

    cfg: Config
    run_dir: Path
    state: dict | None = None  # checkpoint state of a resumed run
    start_iteration: int = 0
    expert: np.ndarray | None = None  # (m, k) float32 reference set for imitation
    init: dict | None = None  # warm start (θ, obs statistics) of a new run


def check_env(cfg: Config) -> None:
    """The env id exists (``module:EnvId`` imports ``module``) and has continuous actions."""
    import gymnasium as gym

    import bges.envs  # noqa: F401  (registers the bges environments)
    from bges.envs.make import env_spaces, headless

    module, _, name = cfg.env.rpartition(":")  # gymnasium's "module:EnvId" form
    headless(cfg.env)
    try:
        if module:
            importlib.import_module(module)
        gym.spec(name)
    except ImportError as err:
        raise ConfigError(f"env id {cfg.env!r}: cannot import {module!r}: {err}") from None
    except gym.error.Error as err:
        hint = ""
        if not module and "dm_control/" in name:  # shimmy registers dm_control on import
            hint = f" (a DeepMind Control task is env = 'shimmy:{name}')"
        raise ConfigError(f"unknown env id {cfg.env!r}: {err}{hint}") from None
    try:
        env_spaces(cfg.env, cfg.env_kwargs)
    except TypeError as err:
        raise ConfigError(f"env {cfg.env!r} rejects env_kwargs {cfg.env_kwargs}: {err}") from None
    except ValueError as err:
        raise ConfigError(str(err)) from None


def load_expert(spec: str) -> np.ndarray | None:
    """Expert embeddings ``(m, k)`` from an .npz path or a shipped expert name."""
    if not spec:
        return None
    path = resolve_expert_path(spec)
    try:
        with np.load(path, allow_pickle=False) as npz:
            emb = np.asarray(npz["embeddings"], dtype=np.float32)
    except (OSError, ValueError, KeyError) as err:
        raise ConfigError(f"cannot read expert embeddings from {path}: {err}") from None
    if emb.ndim != 2 or emb.shape[0] < 1 or not np.isfinite(emb).all():
        raise ConfigError(f"expert embeddings in {path} must be a finite (m, k) array")
    return emb


def load_init(cfg: Config) -> dict | None:
    """θ ``(P,)`` and packed observation statistics of ``cfg.init``'s checkpoint, or None.

    ``cfg.init`` is a run directory (its latest checkpoint) or a checkpoint directory. The
    source must have the same env and policy architecture, so its θ fits this run's policy.
    """
    if not cfg.init:
        return None
    path = Path(cfg.init)
    try:
        ckpt = path if (path / "meta.json").is_file() else latest_checkpoint(path)
        _, state, meta = load_checkpoint(ckpt)
        source = stored_config(meta["config"])
        theta = np.asarray(state["theta"], dtype=np.float64)
        obs_stat = np.asarray(state["obs_stat"], dtype=np.float64)
    except CheckpointError as err:
        raise ConfigError(f"init {cfg.init!r}: {err}") from None
    except (ConfigError, KeyError, TypeError, ValueError) as err:
        raise ConfigError(f"init {cfg.init!r}: checkpoint {ckpt} is unreadable: {err}") from None
    for key in ("env", "env_kwargs", "policy", "hidden_sizes", "policy_bias"):
        if getattr(source, key) != getattr(cfg, key):
            raise ConfigError(
                f"init {cfg.init!r} was trained with {key} = {getattr(source, key)!r}, "
                f"this run has {getattr(cfg, key)!r}"
            )
    return {"theta": theta, "obs_stat": obs_stat, "checkpoint": str(ckpt)}


def embedding_dim(cfg: Config) -> int:
    """Length of the run's embedding vector, from a one-step dummy trajectory."""
    from bges.behavior.embeddings import Trajectory, embed
    from bges.envs.make import env_spaces

    obs_dim, act_dim, _, _ = env_spaces(cfg.env, cfg.env_kwargs)
    traj = Trajectory(np.zeros((2, obs_dim)), np.zeros((1, act_dim)), np.zeros(1), np.zeros((2, 2)))
    return int(embed(get_embedding(cfg.embedding), traj, cfg.horizon).shape[0])


def default_run_dir(cfg: Config) -> Path:
    name = cfg.env.replace("/", "-").replace(":", "-")
    return Path("runs") / f"{name}_{cfg.algo}_s{cfg.seed}_{time.strftime('%Y%m%d-%H%M%S')}"


def _check_new_run_dir(run_dir: Path) -> None:
    if run_dir.is_file():
        raise ConfigError(f"run directory {run_dir} is a file; give --out a folder to create")
    for parent in run_dir.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ConfigError(f"cannot create run directory {run_dir}: {parent} is a file")
            break
    if run_dir.is_dir() and any(run_dir.iterdir()):
        raise ConfigError(
            f"run directory {run_dir} exists and is not empty; "
            "use --resume to continue it or choose another --out"
        )


def _config_of(config: Config | str | Mapping | None, overrides: Sequence[str]) -> Config:
    """A Config as given (its values are all explicit) with ``overrides``; a mapping or a
    TOML file resolved like ``--config`` (the algorithm's defaults under them)."""
    changes = parse_set(list(overrides))
    if isinstance(config, Config):
        reject_unread(changes.get("algo", config.algo), changes)
        return validate(from_mapping(changes, config))
    if isinstance(config, Mapping):
        return resolve({**config, **changes})
    return build_config(config, list(overrides))


def _resume_plan(run_dir: Path, overrides: Sequence[str]) -> RunPlan:
    try:
        iteration, state, meta = load_checkpoint(latest_checkpoint(run_dir))
        base = stored_config(meta["config"])
    except CheckpointError as err:
        raise ConfigError(str(err)) from None
    except (ConfigError, KeyError, TypeError) as err:
        raise ConfigError(f"checkpoint in {run_dir} has a bad config: {err}") from None
    changes = parse_set(list(overrides))
    resumable = resumable_keys(base.algo)
    bad = sorted(set(changes) - resumable)
    if bad:
        raise ConfigError(
            f"cannot change {', '.join(bad)} when resuming; only {', '.join(sorted(resumable))}"
        )
    reject_unread(base.algo, changes)
    cfg = validate(from_mapping(changes, base))
    if iteration >= cfg.iterations:
        raise ConfigError(
            f"run already has {iteration} iterations; extend it with "
            f"--set iterations=N (N > {iteration})"
        )
    return RunPlan(cfg, run_dir, state, iteration)


def prepare(
    config: Config | str | Mapping[str, Any] | None = None,
    run_dir: str | Path | None = None,
    *,
    overrides: Sequence[str] = (),
    resume: bool = False,
) -> RunPlan:
    """Check a run before anything starts; ConfigError (one line) on bad input.

    Args:
        config: a :class:`~bges.config.Config`, a TOML path or shipped config name, a mapping
            of config keys, or None (the defaults). Ignored with ``resume``.
        run_dir: the run directory (default ``runs/<env>_<algo>_s<seed>_<time>``); with
            ``resume`` the run to continue.
        overrides: ``key=value`` strings, as ``--set`` takes them.
        resume: continue ``run_dir`` from its latest checkpoint.
    """
    if resume:
        if run_dir is None:
            raise ConfigError("resume needs the run directory to continue")
        plan = _resume_plan(Path(run_dir), overrides)
    else:
        cfg = _config_of(config, overrides)
        plan = RunPlan(cfg, Path(run_dir) if run_dir is not None else default_run_dir(cfg))
        _check_new_run_dir(plan.run_dir)
    cfg = plan.cfg
    if cfg.video_every > 0:  # the encoder and a GL backend, before anything starts (and
        # before dm_control is imported: it picks its backend then, MUJOCO_GL)
        from bges.envs.render import RenderError
        from bges.envs.video import check_renders, require_encoder

        try:
            require_encoder(".mp4")
            check_renders(cfg.env)
        except RenderError as err:
            raise ConfigError(f"video_every = {cfg.video_every}: {err}") from None
    check_env(cfg)
    accepts = settings_of(cfg.algo).accepts
    if "expert" in accepts:
        plan.expert = load_expert(cfg.expert)
    if plan.expert is not None and plan.expert.shape[1] != embedding_dim(cfg):
        raise ConfigError(
            f"expert embeddings have dimension {plan.expert.shape[1]}, but {cfg.embedding!r} "
            f"on {cfg.env} with horizon {cfg.horizon} gives {embedding_dim(cfg)}"
        )
    if plan.state is None and "init" in accepts:
        plan.init = load_init(cfg)  # a resumed run has its own θ
    return plan


def train(
    config: Config | str | Mapping[str, Any] | None = None,
    run_dir: str | Path | None = None,
    *,
    overrides: Sequence[str] = (),
    resume: bool = False,
    address: str | None = None,
    progress: bool = False,
) -> dict:
    """Train a policy on Ray (local unless ``address`` names a cluster); what ``bges-train``
    runs. Arguments as :func:`prepare`; ``progress`` shows a bar on a terminal (else one
    line per iteration on stderr).

    Returns the run summary (``summary.json``).

    Raises:
        ConfigError: bad input, before anything is written.
        workers.driver.ConnectError, Interrupted, MasterFailed: see :mod:`workers.driver`.
    """
    plan = prepare(config, run_dir, overrides=overrides, resume=resume)
    from workers.driver import train_plan  # Ray is imported only for a good run

    return train_plan(plan, address=address, progress=progress)
