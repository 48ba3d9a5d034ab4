"""The LeRobotDataset export (sg_bench.data.lerobot): v3.0 layout, columns, metadata, statistics and videos, read
back without lerobot; the round-trip checker; and the round trip through lerobot itself (skipped, with the
reason, when no Python with lerobot is at hand)."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from itertools import pairwise
from pathlib import Path

import imageio.v2 as imageio
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from sg_bench.cli import main
from sg_bench.data.collect import collect
from sg_bench.data.errors import StoreError
from sg_bench.data.lerobot import VideoOptions, export_lerobot
from sg_bench.data.store import EpisodeStore
from sg_bench.errors import ConfigError

ENV = "sg_bench/PineappleBowl-v0"
ROUNDTRIP = Path(__file__).resolve().parents[2] / "benchmarks" / "lerobot_roundtrip.py"
TOLERANCE = 12.0  # mean abs error of one decoded frame, 0..255 levels: yuv420p at crf 18 measured up to 9.3 at
# 32x32 px (colour at 16x16), 5.9 at 64x64


def _lerobot_python() -> str | None:
    if importlib.util.find_spec("lerobot") is not None:
        return sys.executable
    python = os.environ.get("LEROBOT_PYTHON")
    if python and subprocess.run([python, "-c", "import lerobot.datasets.lerobot_dataset"],
                                 capture_output=True).returncode == 0:
        return python
    return None


LEROBOT_PYTHON = _lerobot_python()


def _moving_square(steps: int, h: int, w: int, phase: int) -> np.ndarray:
    """A colour gradient with a bright square moving 2-3 px a step: every frame differs from its neighbours."""
    yy, xx = np.mgrid[:h, :w]
    base = np.stack([xx * 255 // w, yy * 255 // h, np.full((h, w), 60 + 40 * phase)], axis=-1).astype(np.uint8)
    frames = np.repeat(base[None], steps, axis=0)
    for t in range(steps):
        y, x = (2 * t + 3 * phase) % (h - 6), (3 * t + 5 * phase) % (w - 6)
        frames[t, y:y + 6, x:x + 6] = (250, 250 - 60 * phase, 40)
    return frames


def _synthetic_store(path: Path, env_id: str, lengths, size, cameras, state_dim, action_dim, subtasks,
                     drop: tuple[int, str] | None = None) -> Path:
    """A store written through EpisodeStore's API, with known values (`drop`: leave one array out of one episode)."""
    rng = np.random.default_rng(0)
    with EpisodeStore(path, meta={"env_id": env_id, "env_version": "v0", "env_kwargs": {}, "image_size": list(size),
                                  "obs_mode": "rgbd"}, mode="w") as store:
        for e, steps in enumerate(lengths):
            done = np.zeros((steps, len(subtasks)), dtype=bool)
            done[steps // 2:, 0] = True
            done[-1, :] = True
            arrays = {"proprio": rng.normal(size=(steps, state_dim)).astype(np.float32),
                      "action": rng.normal(size=(steps, action_dim)).astype(np.float32),
                      "reward": rng.normal(size=steps).astype(np.float32), "subtask_success": done,
                      **{f"{cam}_rgb": _moving_square(steps, *size, phase=e + c) for c, cam in enumerate(cameras)}}
            if drop and drop[0] == e:
                del arrays[drop[1]]
            store.write_episode(e, arrays, {"steps": steps, "subtask_names": list(subtasks)}, success=True)
    return path


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    path = tmp_path_factory.mktemp("lr") / "pb"
    collect(ENV, 2, path, image_size=32, progress=False, git_commit="test")
    return path


@pytest.fixture(scope="module")
def export(store):
    return export_lerobot(store, store.parent / "export")


@pytest.fixture(scope="module")
def spot_store(tmp_path_factory):
    return _synthetic_store(tmp_path_factory.mktemp("lr") / "spot", "sg_bench/ThrowTrash-v0", (6, 9, 4), (24, 32),
                            ("front", "hand"), 26, 11, ("pick", "in_can"))


def _ref(path: Path) -> dict:
    s = EpisodeStore(path)
    names = s.episodes()
    ref = {k: [s.read_array(n, k) for n in names] for k in ("proprio", "action", "reward", "subtask_success")}
    ref["lengths"] = [len(a) for a in ref["action"]]
    ref["bounds"] = np.concatenate([[0], np.cumsum(ref["lengths"])]).tolist()
    ref["wrist_rgb"] = [s.read_array(n, "wrist_rgb") for n in names]
    return ref


def _files(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())


def test_v30_layout_and_info(export, store):
    ref = _ref(store)
    assert _files(export) == [
        "data/chunk-000/file-000.parquet", "meta/episodes/chunk-000/file-000.parquet", "meta/info.json",
        "meta/stats.json", "meta/subtasks.parquet", "meta/tasks.parquet",
        "videos/observation.images.wrist/chunk-000/file-000.mp4"]
    assert not [p for p in export.parent.iterdir() if p.name.startswith(".tmp-")]
    info = json.loads((export / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 15 and isinstance(info["fps"], int)
    assert info["total_episodes"] == 2 and info["total_frames"] == sum(ref["lengths"]) and info["total_tasks"] == 1
    assert info["robot_type"] == "franka_panda" and info["splits"] == {"train": "0:2"}
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] == "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    assert (info["chunks_size"], info["data_files_size_in_mb"], info["video_files_size_in_mb"]) == (1000, 100, 200)
    f = info["features"]
    assert list(f) == ["observation.images.wrist", "observation.state", "action", "next.reward", "next.done",
                       "next.success", "next.subtask_success", "next.subtasks_completed", "subtask_index",
                       "timestamp", "frame_index", "episode_index", "index", "task_index"]
    cam = f["observation.images.wrist"]
    assert cam["dtype"] == "video" and cam["shape"] == [32, 32, 3] and cam["names"] == ["height", "width", "channels"]
    assert cam["info"]["video.codec"] == "h264" and cam["info"]["video.pix_fmt"] == "yuv420p"
    assert cam["info"]["video.fps"] == 15
    assert f["observation.state"]["shape"] == [22] and f["action"]["shape"] == [7]
    assert f["next.subtask_success"] == {"dtype": "bool", "shape": [2], "names": ["pick", "place"], "fps": 15}
    assert info["sg_bench"]["env_id"] == ENV and info["sg_bench"]["episodes"] == ["ep_000000", "ep_000001"]


def test_frame_table_holds_the_store_values(export, store):
    ref = _ref(store)
    table = pq.read_table(export / "data" / "chunk-000" / "file-000.parquet")
    info = json.loads((export / "meta" / "info.json").read_text())
    assert table.column_names == [k for k, ft in info["features"].items() if ft["dtype"] != "video"]
    assert table.schema.field("observation.state").type == pa.list_(pa.float32(), 22)  # fixed size, as lerobot reads
    assert table.schema.field("next.subtask_success").type == pa.list_(pa.bool_(), 2)
    assert table.schema.field("timestamp").type == pa.float32() and table.schema.field("index").type == pa.int64()
    col = {k: table[k].to_numpy(zero_copy_only=False) for k in table.column_names}

    def stacked(key):
        return np.stack(col[key])

    assert table.num_rows == ref["bounds"][-1]
    np.testing.assert_array_equal(stacked("observation.state"), np.concatenate(ref["proprio"]))
    np.testing.assert_array_equal(stacked("action"), np.concatenate(ref["action"]))
    np.testing.assert_array_equal(col["next.reward"], np.concatenate(ref["reward"]))
    frame_index = np.concatenate([np.arange(t) for t in ref["lengths"]])
    np.testing.assert_array_equal(col["frame_index"], frame_index)
    np.testing.assert_array_equal(col["episode_index"], np.repeat([0, 1], ref["lengths"]))
    np.testing.assert_array_equal(col["index"], np.arange(ref["bounds"][-1]))
    np.testing.assert_array_equal(col["timestamp"], (frame_index / 15).astype(np.float32))
    np.testing.assert_array_equal(np.flatnonzero(col["next.done"]) + 1, ref["bounds"][1:])
    done = np.concatenate(ref["subtask_success"])
    np.testing.assert_array_equal(stacked("next.subtask_success"), done)
    np.testing.assert_array_equal(col["next.success"], done.all(1))
    np.testing.assert_array_equal(col["next.subtasks_completed"], done[:, 0].astype(int) + (done[:, 0] & done[:, 1]))
    # the subtask being worked on: pick until pick is done (the step after), then place
    for e in range(2):
        sub = col["subtask_index"][ref["bounds"][e]:ref["bounds"][e + 1]]
        picked = int(np.argmax(ref["subtask_success"][e][:, 0]))
        assert (sub[:picked + 1] == 0).all() and (sub[picked + 1:] == 1).all() and 0 < picked < len(sub) - 1
    assert (col["task_index"] == 0).all()


def test_episode_rows_tasks_and_subtasks(export, store):
    ref = _ref(store)
    eps = pq.read_table(export / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    assert [e["episode_index"] for e in eps] == [0, 1] and [e["length"] for e in eps] == ref["lengths"]
    assert [e["tasks"] for e in eps] == [["put the pineapple in the bowl"]] * 2
    spans = list(pairwise(ref["bounds"]))
    assert [(e["dataset_from_index"], e["dataset_to_index"]) for e in eps] == spans
    key = "videos/observation.images.wrist"
    timestamps = [(e[f"{key}/from_timestamp"], e[f"{key}/to_timestamp"]) for e in eps]
    assert timestamps == [(b / 15, b2 / 15) for b, b2 in spans]
    assert all((e["data/chunk_index"], e["data/file_index"], e[f"{key}/file_index"]) == (0, 0, 0) for e in eps)
    np.testing.assert_allclose(eps[1]["stats/action/mean"], ref["action"][1].astype(np.float64).mean(0), rtol=1e-12)
    assert eps[0]["stats/observation.images.wrist/count"] == [ref["lengths"][0]]
    tasks = pd.read_parquet(export / "meta" / "tasks.parquet")
    assert tasks.index.tolist() == ["put the pineapple in the bowl"] and tasks["task_index"].tolist() == [0]
    subtasks = pd.read_parquet(export / "meta" / "subtasks.parquet")
    assert subtasks.index.tolist() == ["pick", "place"] and subtasks["subtask_index"].tolist() == [0, 1]


def test_stats_are_exact(export, store):
    ref = _ref(store)
    stats = json.loads((export / "meta" / "stats.json").read_text())
    action = np.concatenate(ref["action"]).astype(np.float64)
    np.testing.assert_allclose(stats["action"]["mean"], action.mean(0), rtol=1e-9)
    np.testing.assert_allclose(stats["action"]["std"], action.std(0), rtol=1e-9)
    np.testing.assert_allclose(stats["action"]["q99"], np.quantile(action, 0.99, axis=0), rtol=1e-9)
    assert stats["action"]["count"] == [len(action)] and stats["next.success"]["max"] == [1.0]
    frames = np.concatenate(ref["wrist_rgb"]).astype(np.float64) / 255
    img = {k: np.array(v) for k, v in stats["observation.images.wrist"].items()}
    assert img["mean"].shape == (3, 1, 1) and img["count"].tolist() == [len(frames)]
    np.testing.assert_allclose(img["mean"].ravel(), frames.mean(axis=(0, 1, 2)), rtol=1e-9)
    np.testing.assert_allclose(img["std"].ravel(), frames.std(axis=(0, 1, 2)), rtol=1e-6)
    np.testing.assert_array_equal(img["min"].ravel(), frames.min(axis=(0, 1, 2)))
    np.testing.assert_array_equal(img["max"].ravel(), frames.max(axis=(0, 1, 2)))
    np.testing.assert_array_equal(img["q50"].ravel(), np.quantile(frames, 0.5, axis=(0, 1, 2), method="inverted_cdf"))


def test_video_frames_follow_the_store(export, store):
    ref = _ref(store)
    decoded = np.stack(imageio.mimread(export / "videos" / "observation.images.wrist" / "chunk-000" / "file-000.mp4",
                                       memtest=False)).astype(np.int16)
    stored = np.concatenate(ref["wrist_rgb"]).astype(np.int16)
    assert decoded.shape == stored.shape
    err = np.abs(decoded - stored).mean(axis=(1, 2, 3))
    assert err.max() <= TOLERANCE, f"frame {err.argmax()} is off by {err.max():.2f} levels on average"
    # the second episode starts at its from_timestamp * fps: its first frame, not the first episode's last
    b = ref["bounds"][1]
    assert np.abs(decoded[b] - stored[b]).mean() < np.abs(decoded[b] - stored[b - 1]).mean()


def test_two_cameras_and_files_that_roll_over(spot_store, tmp_path):
    out = export_lerobot(spot_store, tmp_path / "spot", data_file_mb=1e-6, video_file_mb=1e-6)
    cams = ("observation.images.front", "observation.images.hand")
    assert _files(out) == sorted(
        [f"data/chunk-000/file-00{i}.parquet" for i in range(3)]
        + [f"videos/{c}/chunk-000/file-00{i}.mp4" for c in cams for i in range(3)]
        + ["meta/episodes/chunk-000/file-000.parquet", "meta/info.json", "meta/stats.json", "meta/subtasks.parquet",
           "meta/tasks.parquet"])
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["fps"] == 10 and info["robot_type"] == "spot" and info["total_frames"] == 19
    assert [info["features"][c]["shape"] for c in cams] == [[24, 32, 3]] * 2
    assert info["features"]["observation.state"]["shape"] == [26] and info["features"]["action"]["shape"] == [11]
    eps = pq.read_table(out / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    for e, (start, steps) in enumerate([(0, 6), (6, 9), (15, 4)]):
        assert (eps[e]["dataset_from_index"], eps[e]["dataset_to_index"], eps[e]["data/file_index"]) == (
            start, start + steps, e)
        for c in cams:
            assert (eps[e][f"videos/{c}/file_index"], eps[e][f"videos/{c}/from_timestamp"],
                    eps[e][f"videos/{c}/to_timestamp"]) == (e, 0.0, steps / 10)
        table = pq.read_table(out / f"data/chunk-000/file-00{e}.parquet")
        assert table["index"].to_pylist() == list(range(start, start + steps))
    hand = np.stack(imageio.mimread(out / f"videos/{cams[1]}/chunk-000/file-001.mp4")).astype(np.int16)
    stored = EpisodeStore(spot_store).read_array("ep_000001", "hand_rgb").astype(np.int16)
    assert hand.shape == stored.shape and np.abs(hand - stored).mean(axis=(1, 2, 3)).max() <= TOLERANCE


def test_v21_layout_behind_the_flag(spot_store, tmp_path):
    out = export_lerobot(spot_store, tmp_path / "v21", codebase_version="v2.1")
    assert "data/chunk-000/episode_000002.parquet" in _files(out)
    assert "videos/chunk-000/observation.images.hand/episode_000001.mp4" in _files(out)
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v2.1" and info["total_chunks"] == 1 and info["total_videos"] == 6
    assert "data_files_size_in_mb" not in info
    assert [json.loads(x)["length"] for x in (out / "meta" / "episodes.jsonl").read_text().splitlines()] == [6, 9, 4]
    stats = [json.loads(x) for x in (out / "meta" / "episodes_stats.jsonl").read_text().splitlines()]
    assert [s["stats"]["frame_index"]["max"] for s in stats] == [[5.0], [8.0], [3.0]]
    assert pq.read_table(out / "data/chunk-000/episode_000001.parquet")["index"].to_pylist() == list(range(6, 15))
    assert len(imageio.mimread(out / "videos/chunk-000/observation.images.front/episode_000001.mp4")) == 9


def test_refusals_name_the_fix(store, export, tmp_path):
    with pytest.raises(StoreError, match="overwrite"):
        export_lerobot(store, export)
    with pytest.raises(ConfigError, match="v3.0"):
        export_lerobot(store, tmp_path / "x", codebase_version="v4.0")
    with pytest.raises(ConfigError, match="yuv444p"):
        VideoOptions(pix_fmt="rgb24")
    with pytest.raises(ConfigError, match="0 \\(best\\)"):
        VideoOptions(crf=60)
    odd = _synthetic_store(tmp_path / "odd", ENV, (3,), (15, 15), ("wrist",), 22, 7, ("pick", "place"))
    with pytest.raises(ConfigError, match="yuv444p"):
        export_lerobot(odd, tmp_path / "odd_out")
    assert export_lerobot(odd, tmp_path / "odd_out", video=VideoOptions(pix_fmt="yuv444p")).is_dir()


def test_a_failed_export_leaves_the_old_one_and_no_temporary(tmp_path):
    damaged = _synthetic_store(tmp_path / "dmg", ENV, (3, 4), (16, 16), ("wrist",), 22, 7, ("pick", "place"),
                               drop=(1, "wrist_rgb"))
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("old export")
    with pytest.raises(StoreError, match="ep_000001.*wrist_rgb"):
        export_lerobot(damaged, out, overwrite=True)
    assert _files(out) == ["keep.txt"] and sorted(p.name for p in tmp_path.iterdir()) == ["dmg", "out"]


def test_cli_export(store, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # a relative output folder: its two episodes' videos are joined into one file
    out = Path("cli")
    assert main(["export-lerobot", str(store), str(out), "--pix-fmt", "yuv444p", "--crf", "10", "--quiet"]) == 0
    assert f"wrote {out}: 2 episodes" in capsys.readouterr().out
    assert len(list((out / "videos" / "observation.images.wrist").rglob("*.mp4"))) == 1
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["features"]["observation.images.wrist"]["info"]["video.pix_fmt"] == "yuv444p"
    assert info["sg_bench"]["video"] == {"pix_fmt": "yuv444p", "crf": 10, "gop": 2}
    assert main(["export-lerobot", str(store), str(out)]) == 3
    assert "--overwrite" in capsys.readouterr().err


def _roundtrip_module():
    spec = importlib.util.spec_from_file_location("lerobot_roundtrip", ROUNDTRIP)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_roundtrip_checker_catches_offsets_and_changed_values(export, store):
    """Feed the checker what a faithful loader returns (read from the export here), then break it."""
    rt = _roundtrip_module()
    table = pq.read_table(export / "data" / "chunk-000" / "file-000.parquet")
    loaded = {k: np.stack(table[k].to_numpy(zero_copy_only=False)) for k in table.column_names}
    loaded["observation.images.wrist"] = np.stack(imageio.mimread(
        export / "videos" / "observation.images.wrist" / "chunk-000" / "file-000.mp4", memtest=False))
    ref = _ref(store)
    n, bounds = ref["bounds"][-1], ref["bounds"]
    loaded["task"] = np.array(["put the pineapple in the bowl"] * n)
    loaded["subtask"] = np.array([["pick", "place"][i] for i in loaded["subtask_index"]])
    loaded["pad_after_last"] = np.array([[False, True]] * 2)
    loaded["pad_before_first"] = np.array([[True, False]] * 2)
    meta = {"len": n, "num_episodes": 2, "fps": 15, "from_index": bounds[:-1], "to_index": bounds[1:],
            "stats_keys": ["action", "observation.state", "observation.images.wrist"]}
    good = rt.compare(store, loaded, meta, TOLERANCE)
    assert all(good["checks"].values()), good
    late = dict(loaded, **{"observation.images.wrist": np.roll(loaded["observation.images.wrist"], 1, axis=0)})
    result = rt.compare(store, late, meta, TOLERANCE)
    assert not result["checks"]["wrist_aligned"] and result["video"]["wrist"]["best_shift_per_episode"] == [1, 1]
    action = loaded["action"].copy()
    action[5, 0] = np.nextafter(action[5, 0], np.float32(np.inf))
    assert not rt.compare(store, dict(loaded, action=action), meta, TOLERANCE)["checks"]["action_exact"]
    moved = dict(meta, from_index=[0, bounds[1] + 1])
    assert not rt.compare(store, loaded, moved, TOLERANCE)["checks"]["episode_bounds"]
    # the subtask worked on, by index and by name: one frame moved on early, or no name handed out at all
    early = loaded["subtask_index"].copy()
    early[np.flatnonzero(np.diff(early) == 1)[0]] = 1
    checks = rt.compare(store, dict(loaded, subtask_index=early), meta, TOLERANCE)["checks"]
    assert not checks["subtask_index"] and checks["subtask"]
    nameless = {k: v for k, v in loaded.items() if k != "subtask"}
    assert not rt.compare(store, nameless, meta, TOLERANCE)["checks"]["subtask"]


@pytest.mark.skipif(LEROBOT_PYTHON is None, reason="lerobot is not importable here and LEROBOT_PYTHON is unset")
def test_roundtrip_names_subtasks_from_the_table_when_lerobot_does_not(export):
    """lerobot 0.7 hands out `subtask_index` and no `subtask`: the loader half names it from meta/subtasks.parquet."""
    code = ("import sys, numpy as np; sys.path.insert(0, sys.argv[1]); import lerobot_roundtrip as rt\n"
            "from lerobot.datasets.lerobot_dataset import LeRobotDataset\n"
            "ds = LeRobotDataset(rt.REPO_ID, root=sys.argv[2], video_backend='pyav')\n"
            "print(rt._video_backend(ds), *rt._subtask_names(ds, sys.argv[2], np.array([[0], [1], [0]])))")
    run = subprocess.run([LEROBOT_PYTHON, "-c", code, str(ROUNDTRIP.parent), str(export)], capture_output=True,
                         text=True)
    assert run.returncode == 0, run.stderr[-3000:]
    assert run.stdout.split() == ["pyav", "pick", "place", "pick"]


@pytest.mark.skipif(LEROBOT_PYTHON is None, reason="lerobot is not importable here and LEROBOT_PYTHON is unset (or "
                    "its Python cannot import lerobot): `python -m venv V && V/bin/pip install lerobot`, then "
                    "LEROBOT_PYTHON=V/bin/python")
@pytest.mark.parametrize("which", ["pineapple_bowl", "spot_two_cameras_rolled_files"])
def test_lerobot_loads_the_export(which, store, spot_store, tmp_path):
    args = [str(store)] if which == "pineapple_bowl" else [str(spot_store), "--data-file-mb", "1e-6",
                                                           "--video-file-mb", "1e-6"]
    run = subprocess.run([sys.executable, str(ROUNDTRIP), "--lerobot-python", LEROBOT_PYTHON, "--store", *args,
                          "--out", str(tmp_path / "export"), "--tolerance", str(TOLERANCE)],
                         capture_output=True, text=True)
    assert run.returncode in (0, 1), run.stdout + run.stderr
    result = json.loads(run.stdout.strip().splitlines()[-1])
    frames = _ref(store)["bounds"][-1] if which == "pineapple_bowl" else 19
    assert result["codebase_version"] == "v3.0" and result["frames"] == frames
    failed = [k for k, ok in result["checks"].items() if not ok]
    assert not failed and result["ok"], (failed, result["video"])
    cams = ["wrist"] if which == "pineapple_bowl" else ["front", "hand"]
    assert sorted(result["video"]) == sorted(cams)
    assert all(v["max_frame_mean_abs_error"] <= TOLERANCE and v["misaligned_frames"] == 0
               for v in result["video"].values())
