"""Videos of a policy (issue 39): ``bges-eval --video`` and ``video_every``; every shipped
env renders headless; bad input is one line and exit 2, before anything is written."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pyarrow.parquet as pq
import pytest

from bges.app.cli import eval_main
from bges.common.checkpoint import save_checkpoint
from bges.common.running_stat import RunningStat
from bges.config import build_config, stored_dict, to_toml
from bges.envs import render


def _around_the_wall(run: Path) -> Path:
    """A Point run directory whose policy goes around the U: full thrust in x, and in y
    clip(7 − x/2) (up until the wall's end, then back down), as the linear policy of the
    shipped config (θ = W (2 × 6) row by row, then b)."""
    cfg = build_config("point")
    run.mkdir()
    (run / "config.toml").write_text(to_toml(cfg))
    w = np.zeros((2, 6))
    w[1, 0] = -0.5
    theta = np.concatenate([w.ravel(), [1.0, 7.0]])
    state = {"theta": theta, "obs_stat": RunningStat.zeros(6).to_array()}
    save_checkpoint(run, 1, state, {"config": stored_dict(cfg)})
    return run


def _agent_x(frame: np.ndarray) -> float:
    """Mean column of the point's orange-red pixels (below the caption strip)."""
    f = frame[16:].astype(int)
    mask = (f[..., 0] > 120) & (f[..., 0] - f[..., 2] > 60) & (f[..., 0] - f[..., 1] > 15)
    assert mask.sum() > 5, "no agent pixels"
    return float(np.nonzero(mask)[1].mean())


def _wall_columns(frame: np.ndarray) -> tuple[int, int]:
    """First and last column of the U's light grey walls."""
    f = frame[16:].astype(int)
    grey = (f.min(-1) > 150) & (f.max(-1) - f.min(-1) < 25)
    cols = np.nonzero(grey.sum(0) > 3)[0]
    return int(cols.min()), int(cols.max())


def test_a_point_video_shows_the_path_past_the_wall(tmp_path, capsys):
    run = _around_the_wall(tmp_path / "run")
    video = tmp_path / "point.mp4"
    assert eval_main([str(run), "--episodes", "2", "--video", str(video)]) == 0
    doc = json.loads(capsys.readouterr().out)
    frames = iio.imread(video)
    assert frames.shape == (2 * 51, 240, 320, 3) == (doc["frames"], 240, 320, 3)  # 50 steps + 1
    assert doc["video"] == str(video) and doc["returns"][0] > -900  # the eval's own returns
    first, last = frames[0], frames[50]
    assert np.abs(last.astype(int) - first).mean() > 0.5  # the episode moves
    left, right = _wall_columns(first)
    assert _agent_x(first) < left and _agent_x(last) > right  # start's side → goal's side
    assert not list(tmp_path.glob(".*"))  # no temporary file left


_RENDER = """
import sys
import numpy as np
import bges
from bges.envs.render import make_render_env

env = make_render_env(sys.argv[1], 20, {}, (120, 160))
env.reset(seed=0)
first = env.render()
for _ in range(10):
    env.step(np.full(env.action_space.shape, 0.7))
last = env.render()
print(first.shape, first.dtype, np.abs(last.astype(int) - first).mean() > 0.1)
"""


@pytest.mark.parametrize("env_id", ["bges/Quadruped-v0", "bges/Multigoal-v0", "Hopper-v5",
                                    "shimmy:dm_control/cheetah-run-v0"])  # fmt: skip
def test_every_shipped_env_renders_frames_that_change(env_id):
    """In a fresh process, as bges-eval renders (dm_control picks its GL backend at import,
    so a process that imported it without one cannot render)."""
    out = subprocess.run([sys.executable, "-c", _RENDER, env_id], capture_output=True,
                         text=True, timeout=120)  # fmt: skip
    assert out.stdout.split() == ["(120,", "160,", "3)", "uint8", "True"], out.stderr[-2000:]


def test_a_gif_decodes_to_its_frames(tmp_path, capsys):
    run = _around_the_wall(tmp_path / "run")
    gif = tmp_path / "p.gif"
    assert eval_main([str(run), "--episodes", "1", "--video", str(gif)]) == 0
    assert json.loads(capsys.readouterr().out)["frames"] == 51
    assert iio.imread(gif).shape[:3] == (51, 240, 320)


def test_bad_video_output_is_one_line_and_exit_2_before_anything_is_written(
    tmp_path, capsys, monkeypatch
):
    run = _around_the_wall(tmp_path / "run")
    (tmp_path / "old.mp4").write_bytes(b"keep")
    cases = [
        (tmp_path / "no" / "v.mp4", "no folder"),
        (tmp_path / "v.avi", "a video is .mp4 or .gif, got '.avi'"),
        (tmp_path / "old.mp4", "exists; not overwriting it"),
    ]
    for path, needle in cases:
        assert eval_main([str(run), "--video", str(path)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and needle in err and "Traceback" not in err, err
    # no encoder: one line naming the extra
    with monkeypatch.context() as m:
        m.setitem(__import__("sys").modules, "imageio_ffmpeg", None)
        assert eval_main([str(run), "--video", str(tmp_path / "v.mp4")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "pip install 'bges[video]'" in err, err
    # no OpenGL backend: one line naming what to install, nothing written
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setattr(render, "_try", lambda backend: "no such library")
    assert eval_main([str(run), "--video", str(tmp_path / "v.mp4")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no headless OpenGL backend" in err and "libegl1" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.mp4", "run"]
    assert (tmp_path / "old.mp4").read_bytes() == b"keep"


def _columns(run: Path) -> dict:
    from bges.common.records import IterationResult

    table = pq.read_table(run / "metrics.parquet")
    return {f: table.column(f).to_pylist() for f in IterationResult.__dataclass_fields__}


@pytest.mark.service
def test_videos_during_training_change_nothing_and_reach_tensorboard(ray_session, tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from bges.common.checkpoint import latest_checkpoint, load_checkpoint
    from workers.driver import train

    sets = ["iterations=4", "num_perturbations=8", "noise_size=100000", "num_workers=2"]
    train(build_config("point", [*sets, "video_every=2"]), tmp_path / "with", progress=False)
    train(build_config("point", sets), tmp_path / "without", progress=False)
    assert _columns(tmp_path / "with") == _columns(tmp_path / "without")
    thetas = [
        load_checkpoint(latest_checkpoint(tmp_path / r))[1]["theta"] for r in ("with", "without")
    ]
    np.testing.assert_array_equal(*thetas)
    videos = sorted(p.name for p in (tmp_path / "with" / "videos").iterdir())
    assert videos == ["iter-000002.mp4", "iter-000004.mp4"]
    assert iio.imread(tmp_path / "with" / "videos" / videos[0]).shape == (51, 240, 320, 3)
    assert not (tmp_path / "without" / "videos").exists()
    acc = EventAccumulator(str(tmp_path / "with" / "tb"), size_guidance={"images": 0})
    acc.Reload()
    steps = _columns(tmp_path / "with")["timesteps_total"]
    assert [e.step for e in acc.Images("video")] == [steps[1], steps[3]]
