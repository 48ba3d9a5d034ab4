"""The sg-bench command line: the default job, the scene-graph viewer and the resumable expert evaluation."""

from __future__ import annotations

import json

import imageio.v2 as imageio

from sg_bench.cli import main


def test_rollout_writes_the_wrist_camera_video(tmp_path, capsys):
    out = tmp_path / "r.mp4"
    assert main(["rollout", "--episodes", "1", "--size", "32", "--out", str(out)]) == 0
    steps = int(capsys.readouterr().out.split("steps=")[1].split()[0])
    frames = imageio.mimread(out, memtest=False)
    assert len(frames) == steps and frames[0].shape == (32, 32, 3)


def test_view_writes_a_png_strip(tmp_path, capsys):
    out = tmp_path / "v.png"
    assert main(["view", "sg_bench/PineappleBowl-v0", "--size", "32", "--strip", "3", "--out", str(out)]) == 0
    img = imageio.imread(out)
    assert img.shape == (3 * 64, 128, 3)
    assert "node 0: pineapple" in capsys.readouterr().out


def test_expert_eval_resumes_without_duplicates(tmp_path):
    out = tmp_path / "eval.jsonl"
    args = ["expert-eval", "--env", "sg_bench/PineappleBowl-v0", "--out", str(out), "--quiet"]
    assert main([*args, "--episodes", "2"]) == 0
    with out.open("a") as f:
        f.write('{"env_id": "sg_bench/Pineapp')  # a line cut short by a killed run
    assert main([*args, "--episodes", "3"]) == 0
    lines = out.read_text().splitlines()
    assert lines[2] == '{"env_id": "sg_bench/Pineapp', "the cut line is left alone, not glued to a new row"
    rows = [json.loads(line) for line in lines if line.endswith("}")]
    assert sorted(r["seed"] for r in rows) == [0, 1, 2]
    assert all(r["success"] and r["git_commit"] for r in rows)


def test_bad_env_kwarg_is_a_clear_error(capsys):
    assert main(["rollout", "--episodes", "1", "--kwarg", "num_toys=5", "--env", "sg_bench/CleanTable-v0"]) == 2
    assert "num_toys=5" in capsys.readouterr().err
