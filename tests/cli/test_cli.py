"""The sg-bench command line: the default job, the scene-graph viewer, the resumable expert evaluation, and what
users get wrong (counts, env ids, kwargs, third-party envs)."""

from __future__ import annotations

import json

import gymnasium as gym
import imageio.v2 as imageio
import pytest

import sg_bench
from sg_bench import cli
from sg_bench.cli import build_parser, main
from sg_bench.data.errors import StoreError
from sg_bench.envs import resolve_env_id
from sg_bench.errors import ConfigError, UnknownEnvError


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
    from sg_bench.provenance import provenance
    assert all({k: r[k] for k in provenance()} == provenance() for r in rows), "each row records the run's provenance"


def test_expert_eval_measures_a_revised_expert_afresh(tmp_path, capsys):
    """A row of an older script (CleanTable's expert is revision 2) does not count as done, nor in the summary."""
    out = tmp_path / "eval.jsonl"
    old = {"env_id": "sg_bench/CleanTable-v0", "env_kwargs": {"num_toys": 1}, "seed": 0, "steps": 800,
           "success": False, "subtasks_completed": 0, "subtask_success": [False, False]}
    out.write_text(json.dumps(old) + "\n")
    assert main(["expert-eval", "--env", "sg_bench/CleanTable-v0", "--kwarg", "num_toys=1", "--episodes", "1",
                 "--out", str(out), "--quiet"]) == 0
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r.get("expert_revision") for r in rows] == [None, 2] and rows[1]["seed"] == 0 and rows[1]["success"]
    summary = [line for line in capsys.readouterr().out.splitlines() if "CleanTable" in line]
    assert len(summary) == 1 and "100.0%" in summary[0] and " 1 " in summary[0]


def test_bad_env_kwarg_is_a_clear_error(capsys):
    assert main(["rollout", "--episodes", "1", "--kwarg", "num_toys=5", "--env", "sg_bench/CleanTable-v0"]) == 2
    assert "num_toys=5" in capsys.readouterr().err


def test_rollout_shows_a_progress_bar(tmp_path, capsys):
    assert main(["rollout", "--env", "sg_bench/PineappleBowl-v0", "--episodes", "1", "--size", "32",
                 "--out", str(tmp_path / "r.mp4")]) == 0
    captured = capsys.readouterr()
    assert "1/1" in captured.err and "episode/s" in captured.err.replace("s/episode", "episode/s"), captured.err
    assert "episode 0: seed=0" in captured.out, "the per-episode line is still printed"


@pytest.mark.parametrize("argv", [
    ["rollout", "--episodes", "0"], ["rollout", "--episodes", "-1"], ["rollout", "--size", "0"],
    ["expert-eval", "--episodes", "0"], ["view", "--strip", "0"], ["view", "--size", "-3"],
    ["view", "--max-steps", "0"], ["collect", "--episodes", "0", "--out", "x"],
    ["collect", "--episodes", "-1", "--out", "x"], ["collect", "--workers", "0", "--out", "x"],
    ["inspect", "d", "--episodes", "-1"], ["inspect", "d", "--frames", "0"],
])
def test_non_positive_counts_are_refused(argv, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2 and "must be at least 1" in capsys.readouterr().err
    assert not any(tmp_path.iterdir()), "nothing was written"


def test_negative_seeds_are_refused(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["rollout", "--seed", "-1"])
    assert exit_.value.code == 2 and "must be 0 or more" in capsys.readouterr().err


def test_env_ids_resolve_without_the_prefix_and_unknown_ones_get_suggestions(capsys):
    parser = build_parser()
    assert parser.parse_args(["rollout", "--env", "PineappleBowl-v0"]).env == "sg_bench/PineappleBowl-v0"
    assert parser.parse_args(["view", "ThrowTrash-v0"]).env == "sg_bench/ThrowTrash-v0"
    assert parser.parse_args(["collect", "--env", "CleanTable-v0", "--out", "x"]).env == "sg_bench/CleanTable-v0"
    assert parser.parse_args(["expert-eval", "--env", "all"]).env == "all"
    assert parser.parse_args(["view", "Reacher-v5"]).env == "Reacher-v5", "third-party ids pass unchanged"
    with pytest.raises(SystemExit) as exit_:
        main(["rollout", "--env", "PinapleBowl-v0"])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and "did you mean 'sg_bench/PineappleBowl-v0'" in err and "Traceback" not in err
    with pytest.raises(UnknownEnvError, match="'Pusher-v5'"):
        resolve_env_id("Pusher")
    env = sg_bench.make("FeedAnimals-v0", obs_mode="state")
    assert env.spec.id == "sg_bench/FeedAnimals-v0"


def test_main_reports_deliberate_errors_and_lets_bugs_through(monkeypatch, capsys):
    def failing(exc):
        def cmd(args):
            raise exc
        return cmd

    monkeypatch.setattr(cli.envs, "cmd_rollout", failing(ConfigError("num_toys=5 is not supported")))
    assert main(["rollout"]) == 2 and "error: num_toys=5" in capsys.readouterr().err
    monkeypatch.setattr(cli.envs, "cmd_rollout", failing(StoreError("store is locked by pid 7")))
    assert main(["rollout"]) == 3
    for bug in (KeyError("subtask_names"), TypeError("f() missing 1 argument"), ValueError("shapes differ")):
        monkeypatch.setattr(cli.envs, "cmd_rollout", failing(bug))
        with pytest.raises(type(bug)):  # a library bug keeps its traceback
            main(["rollout"])
    monkeypatch.undo()
    assert main(["rollout", "--kwarg", "num_toys"]) == 2 and "key=value" in capsys.readouterr().err


@pytest.mark.parametrize("value", ["no", 0, 1, None, "false"])
def test_terminate_on_success_must_be_a_bool(value):
    with pytest.raises(ConfigError, match=r"terminate_on_success=.* must be True or False"):
        gym.make("sg_bench/PineappleBowl-v0", obs_mode="state", terminate_on_success=value)
    env = gym.make("sg_bench/PineappleBowl-v0", obs_mode="state", terminate_on_success=False)
    assert env.unwrapped.terminate_on_success is False


@pytest.mark.parametrize("mode", ["human", "rgb_array_list", "depth_array"])
def test_render_mode_names_the_modes_that_exist(mode):
    with pytest.raises(ConfigError, match=r"render_mode='.*' is not supported; choose None or one of \['rgb_array'\]"):
        gym.make("sg_bench/PineappleBowl-v0", obs_mode="state", render_mode=mode)
    env = gym.make("sg_bench/ThrowTrash-v0", obs_mode="state", render_mode="rgb_array")
    assert env.metadata == {"render_modes": ["rgb_array"], "render_fps": 10.0}, "fps is Spot's 10 Hz control rate"


def test_view_wraps_a_third_party_env(tmp_path, capsys):
    out = tmp_path / "reacher.png"
    assert main(["view", "Reacher-v5"]) == 2
    assert "--instruction" in capsys.readouterr().err, "says what a third-party env needs"
    assert main(["view", "Reacher-v5", "--instruction", "move the fingertip to the target", "--size", "48",
                 "--strip", "4", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "50 steps" in printed and "'fingertip'" in printed and "'target'" in printed and "random actions" in printed
    assert imageio.imread(out).shape == (4 * 96, 192, 3)
    assert main(["view", "Reacher-v5", "--instruction", "x", "--camera", "nope", "--out", str(out)]) == 2
    assert "camera 'nope'" in capsys.readouterr().err


# ----------------------------------------------------------------------------- what a new user met
@pytest.mark.parametrize("verb", ["rollout", "view"])
def test_an_output_file_of_an_unknown_format_is_refused_before_anything_runs(verb, tmp_path, capsys):
    out = tmp_path / "x.txt"
    with pytest.raises(SystemExit) as exit_:
        main([verb, "--out", str(out)])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and "write one of .mp4, .gif" in err
    assert not out.exists()


def test_an_unknown_method_is_a_one_line_error(tmp_path, capsys):
    assert main(["train", "--method", "scene_graf", "--data", str(tmp_path), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert "method='scene_graf': use one of" in err and "scene_graph" in err and "Traceback" not in err


def test_a_failed_train_leaves_no_run_folder(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", "--method", "oracle_state", "--data", str(tmp_path / "none"), "--out", str(out)]) == 3
    assert "not an sg_bench episode store" in capsys.readouterr().err
    assert not out.exists()


def test_help_names_the_main_job_and_every_verb(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    assert "alone runs ``demo``, the main job" in out and "the default job" not in out
    verbs = set(build_parser()._subparsers._group_actions[0].choices)
    for verb in verbs:
        assert f"    {verb}" in out, verb
    assert {"demo", "memory-demand", "list", "sweep"} <= verbs
    demo = build_parser()._subparsers._group_actions[0].choices["demo"]
    assert all(a.help for a in demo._actions if a.dest != "help"), "every demo option is explained"


def test_a_missing_extra_is_named(monkeypatch, capsys):
    def needs_torch(args):
        raise ModuleNotFoundError("No module named 'torch'", name="torch")

    parser = build_parser()
    monkeypatch.setattr(cli, "build_parser", lambda: parser)
    parser._subparsers._group_actions[0].choices["list"].set_defaults(func=needs_torch)
    assert main(["list"]) == 2
    assert 'pip install -e ".[agents]"' in capsys.readouterr().err


def test_evaluate_writes_outside_the_leaderboard_by_default_and_seeds_are_absolute(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["evaluate", "--expert", "privileged", "--env", "PineappleBowl-v0", "--episodes", "1",
                 "--seed", "100003", "--quiet"]) == 0
    rows = [json.loads(line) for line in (tmp_path / "outputs" / "results.jsonl").read_text().splitlines()]
    assert [r["seed"] for r in rows] == [100003]
    assert not (tmp_path / "leaderboard").exists()
    assert main(["evaluate", "--expert", "privileged", "--env", "PineappleBowl-v0", "--seed", "5"]) == 2
    assert "evaluation seeds start at 100000" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["evaluate", "--expert", "privileged", "--env", "PineappleBowl-v0", "--seed-start", "3"])
    with pytest.raises(SystemExit):
        main(["sweep", "--seeds", "2", "--status"])
    assert build_parser().parse_args(["sweep", "--train-seeds", "2"]).train_seeds == 2
    assert build_parser().parse_args(["train", "--method", "rgb", "--data", "d", "--out", "o",
                                      "--train-seed", "3"]).train_seed == 3
