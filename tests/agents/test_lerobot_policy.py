"""LeRobot policies behind the contract (sg_bench.bench.lerobot_policy): the observation mapping from an export's
features and from a policy config's, and the inputs it refuses (no lerobot needed); and, in a Python where lerobot
and sg_bench meet, the round trip: collect, export, lerobot-train ACT and Diffusion for a few CPU steps, then
evaluate through ``sg-bench evaluate --policy`` and replay the same seed."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sg_bench.bench.lerobot_policy import (
    LEROBOT_VENV,
    check_inputs,
    image_size,
    lerobot,
    observation_inputs,
    observation_of,
    read_config,
    to_batch,
)
from sg_bench.bench.policies import policy_spec
from sg_bench.bench.results import ResultsLog
from sg_bench.cli import main
from sg_bench.data.collect import collect, make_env
from sg_bench.data.lerobot import export_lerobot
from sg_bench.envs.rollout import run_episode
from sg_bench.errors import ConfigError

ENV = "sg_bench/PineappleBowl-v0"
FACTORY = "sg_bench.bench.lerobot_policy:lerobot"
HAS_LEROBOT = importlib.util.find_spec("lerobot") is not None
needs_lerobot = pytest.mark.skipif(not HAS_LEROBOT, reason=(
    f"lerobot is not importable in {sys.executable}: run this file with {LEROBOT_VENV}/bin/python -m pytest "
    "(docs/lerobot.md makes that venv)"))
TRAIN_FLAGS = {  # tiny nets, a few CPU steps: a check of the plumbing, not a result
    "act": ["--policy.dim_model=32", "--policy.n_heads=2", "--policy.dim_feedforward=64", "--policy.chunk_size=5",
            "--policy.n_action_steps=5", "--policy.n_encoder_layers=1", "--policy.n_vae_encoder_layers=1",
            "--steps=2", "--batch_size=4"],
    "diffusion": ["--policy.down_dims=[16,32]", "--policy.diffusion_step_embed_dim=16",
                  "--policy.spatial_softmax_num_keypoints=8", "--policy.horizon=8", "--policy.n_action_steps=4",
                  "--policy.drop_n_last_frames=3", "--policy.num_inference_steps=3", "--steps=1", "--batch_size=2"],
}
TIMING = {"env_ms", "perception_ms", "policy_ms", "reset_ms", "wall_s", "perception_stage_ms", "command", "machine"}


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    path = tmp_path_factory.mktemp("lrp") / "store"
    collect(ENV, 2, path, image_size=64, progress=False, git_commit="test")
    return path


@pytest.fixture(scope="module")
def export(store):
    return export_lerobot(store, store.parent / "export")


def _env(size: int = 64):
    return make_env(ENV, {}, size, "rgbd")


def _fake_policy(root: Path, size: int = 64, action: int = 7, extra: dict | None = None) -> Path:
    """A folder with a LeRobot policy's config.json (and an empty weights file): what the checks read."""
    root.mkdir(parents=True)
    features = {"observation.images.wrist": {"type": "VISUAL", "shape": [3, size, size]},
                "observation.state": {"type": "STATE", "shape": [22]}, **(extra or {})}
    (root / "config.json").write_text(json.dumps({"type": "act", "input_features": features,
                                                  "output_features": {"action": {"type": "ACTION",
                                                                                 "shape": [action]}}}))
    (root / "model.safetensors").write_bytes(b"")
    return root


# --------------------------------------------------------------------------- no lerobot needed
def test_an_exports_features_map_to_the_envs_observations(export, store):
    info = json.loads((export / "meta" / "info.json").read_text())
    inputs = observation_inputs(info["features"])
    assert {(i.feature, i.obs_key, i.shape) for i in inputs} == {
        ("observation.images.wrist", "wrist_rgb", (64, 64, 3)), ("observation.state", "proprio", (22,))}
    assert image_size(inputs) == 64
    env = _env()
    try:
        check_inputs(inputs, env.observation_space)
        obs, _ = env.reset(seed=3)
    finally:
        env.close()
    batch = to_batch(obs, inputs)
    assert batch["observation.images.wrist"].shape == (1, 3, 64, 64)
    assert batch["observation.images.wrist"].dtype == np.float32
    np.testing.assert_array_equal(batch["observation.images.wrist"][0],
                                  obs["wrist_rgb"].transpose(2, 0, 1).astype(np.float32) / 255)
    assert batch["observation.images.wrist"].max() <= 1.0 and batch["observation.images.wrist"].min() >= 0.0
    np.testing.assert_array_equal(batch["observation.state"], obs["proprio"][None])
    # a policy config's input features (channels first) give the same mapping
    config = {"observation.images.wrist": {"type": "VISUAL", "shape": [3, 64, 64]},
              "observation.state": {"type": "STATE", "shape": [22]}}
    assert set(observation_inputs(config)) == set(inputs)


def test_the_checks_name_the_fix(tmp_path):
    env = _env(32)
    try:
        space = env.observation_space
    finally:
        env.close()
    inputs = observation_inputs({"observation.images.wrist": {"type": "VISUAL", "shape": [3, 64, 64]},
                                 "observation.state": {"type": "STATE", "shape": [22]}})
    with pytest.raises(ConfigError, match=r"observation.images.wrist of shape \[64, 64, 3\], the env gives wrist_rgb "
                                          r"of shape \[32, 32, 3\]: evaluate with --size 64"):
        check_inputs(inputs, space)
    front = observation_inputs({"observation.images.front": {"type": "VISUAL", "shape": [3, 32, 32]}})
    with pytest.raises(ConfigError, match=r"the env has no \['front_rgb'\].*cameras \['wrist'\]"):
        check_inputs(front, space)
    with pytest.raises(ConfigError, match=r"reads \['observation.environment_state'\], which no sg_bench env"):
        observation_inputs({"observation.environment_state": {"type": "ENV", "shape": [10]}})
    with pytest.raises(ConfigError, match="renders every camera square"):
        image_size(observation_inputs({"observation.images.wrist": {"type": "VISUAL", "shape": [3, 48, 64]}}))
    with pytest.raises(ConfigError, match="wrist_rgb is float32; a camera's rgb is uint8"):
        to_batch({"wrist_rgb": np.zeros((32, 32, 3), np.float32)}, observation_inputs(
            {"observation.images.wrist": {"type": "VISUAL", "shape": [3, 32, 32]}}))


def test_a_folder_that_is_not_a_lerobot_policy_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="no such folder; give the pretrained_model folder"):
        read_config(tmp_path / "nope")
    run = tmp_path / "run"
    _fake_policy(run / "checkpoints" / "last" / "pretrained_model")
    with pytest.raises(ConfigError, match=r"is a lerobot-train output, not its policy: give path=.*checkpoints/last/"
                                          r"pretrained_model"):
        read_config(run)
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "notes.txt").write_text("")
    with pytest.raises(ConfigError, match=r"not a LeRobot policy folder \(it needs config.json and model.safetensors; "
                                          r"it has \['notes.txt'\]\)"):
        read_config(tmp_path / "empty")
    bad = _fake_policy(tmp_path / "bad")
    (bad / "config.json").write_text(json.dumps({"model_type": "bert"}))
    with pytest.raises(ConfigError, match="not a LeRobot policy config"):
        read_config(bad)
    assert observation_of(_fake_policy(tmp_path / "p96", size=96)).image_size == 96


def test_the_factory_refuses_another_tasks_policy_before_loading_it(tmp_path):
    env = _env()
    try:
        spec = policy_spec(env, lerobot.observation)
        wrong_action = r"outputs actions of shape \[11\], sg_bench/PineappleBowl-v0 takes \[7\]"
        with pytest.raises(ConfigError, match=wrong_action):
            lerobot(spec, str(_fake_policy(tmp_path / "spot", action=11)))
        with pytest.raises(ConfigError, match="evaluate with --size 96"):
            lerobot(spec, str(_fake_policy(tmp_path / "p96", size=96)))
        with pytest.raises(ConfigError, match="threads='2': give a whole number of torch threads"):
            lerobot(spec, str(_fake_policy(tmp_path / "p64")), threads="2")
    finally:
        env.close()


@pytest.mark.skipif(HAS_LEROBOT, reason="lerobot is importable here: the missing-lerobot message does not apply")
def test_without_lerobot_the_cli_names_the_venv(tmp_path, capsys):
    path = _fake_policy(tmp_path / "p")
    res = tmp_path / "r.jsonl"
    code = main(["evaluate", "--policy", FACTORY, "--policy-kwarg", f"path={path}", "--name", "lr", "--env",
                 "PineappleBowl-v0", "--episodes", "1", "--results", str(res), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert "lerobot is not importable in this Python" in err and f"{LEROBOT_VENV}/bin/python -m sg_bench.cli" in err
    assert not res.exists()


# --------------------------------------------------------------------------- the round trip through lerobot
def _train(export: Path, out: Path, kind: str) -> Path:
    """lerobot's own training entry point, on one CPU thread, offline, without backbone weights (a download)."""
    cmd = [sys.executable, "-m", "lerobot.scripts.lerobot_train", "--dataset.repo_id=local/sg_bench_test",
           f"--dataset.root={export}", "--dataset.video_backend=pyav", f"--policy.type={kind}",
           "--policy.device=cpu", "--policy.push_to_hub=false", "--policy.pretrained_backbone_weights=null",
           "--num_workers=0", "--trackio.enable=false", "--log_freq=1", f"--output_dir={out}", *TRAIN_FLAGS[kind]]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}  # one torch thread, as our training
    run = subprocess.run(cmd, check=False, capture_output=True, text=True, env=env)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-6000:]
    path = out / "checkpoints" / "last" / "pretrained_model"
    assert (path / "config.json").is_file() and (path / "policy_preprocessor.json").is_file()
    return path


@pytest.fixture(scope="module")
def trained(export, tmp_path_factory):
    """kind -> its pretrained_model folder, trained on demand (once per module)."""
    root, paths = tmp_path_factory.mktemp("lrp_train"), {}

    def get(kind: str) -> Path:
        if kind not in paths:
            paths[kind] = _train(export, root / kind, kind)
        return paths[kind]

    return get


def _episode_actions(path: Path, seed: int, steps: int = 12) -> np.ndarray:
    """The actions of the first `steps` steps of episode `seed`, from a freshly loaded policy."""
    env = _env()
    try:
        policy = lerobot(policy_spec(env, observation_of(path)), str(path))
        actions = []
        run_episode(env, policy, seed, on_step=lambda s: actions.append(s.action), max_steps=steps)
    finally:
        env.close()
    return np.stack(actions)


def _sampled_actions(path: Path, policy_seeds, steps: int = 6) -> list[np.ndarray]:
    """Per policy seed, the actions for one fixed observation fed `steps` times (the env's seed held fixed)."""
    env = _env()
    try:
        policy = lerobot(policy_spec(env, observation_of(path)), str(path))
        obs, info = env.reset(seed=100000)
    finally:
        env.close()
    out = []
    for seed in policy_seeds:
        policy.reset(seed=seed)
        out.append(np.stack([policy.act(obs, info) for _ in range(steps)]))
    return out


@needs_lerobot
@pytest.mark.slow
def test_act_trained_by_lerobot_gets_rows_through_the_cli(trained, tmp_path, capsys):
    path = trained("act")
    assert observation_of(path).image_size == 64
    rows = []
    for name in ("a", "b"):
        res = tmp_path / f"{name}.jsonl"
        assert main(["evaluate", "--policy", FACTORY, "--policy-kwarg", f"path={path}", "--name", "lerobot_act",
                     "--env", "PineappleBowl-v0", "--episodes", "1", "--results", str(res), "--quiet"]) == 0
        (row,) = ResultsLog(res).rows()
        rows.append(row)
    row = rows[0]
    policy = row["config"]["policy"]
    assert (row["method"], row["seed"], row["env_id"]) == ("lerobot_act", 100000, ENV)
    assert policy["submitted"] and policy["source"] == FACTORY and policy["kwargs"] == {"path": str(path)}
    assert policy["version"] and policy["observation"] == {"obs_mode": "rgbd", "image_size": 64, "scene_graph": None}
    assert row["steps"] > 0 and row["subtask_names"] == ["pick", "place"]
    assert "--policy sg_bench.bench.lerobot_policy:lerobot" in row["command"]
    # the same policy on the same seed: the same episode, row for row (timings aside)
    same = [{k: v for k, v in r.items() if k not in TIMING} for r in rows]
    assert same[0] == same[1]
    capsys.readouterr()


@needs_lerobot
@pytest.mark.slow
@pytest.mark.parametrize("kind", ["act", "diffusion"])
def test_the_same_seed_gives_the_same_actions(kind, trained):
    path = trained(kind)
    first = _episode_actions(path, 100000)
    assert first.shape == (12, 7) and first.dtype == np.float32 and np.isfinite(first).all()
    np.testing.assert_array_equal(first, _episode_actions(path, 100000))
    a, again, other = _sampled_actions(path, [1, 1, 2])
    np.testing.assert_array_equal(a, again)
    if kind == "diffusion":  # its sampling noise follows the seed given to reset
        assert not np.array_equal(a, other)
    else:  # ACT at inference takes the prior's mean: no noise to seed
        np.testing.assert_array_equal(a, other)
