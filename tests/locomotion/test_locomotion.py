"""The Spot locomotion MDP, resumable PPO training, the numpy policy export and the learned base."""

from __future__ import annotations

import json
import pickle

import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from sg_bench.envs.robots.spot import ARM_JOINTS, MAX_SPEED
from sg_bench.envs.robots.spot_legs import OBS_DIM, SHIPPED_POLICY, LocomotionPolicy
from sg_bench.locomotion.env import (
    ARM_CARRY,
    ARM_CARRY_JITTER,
    REWARD_SCALES,
    TERMINATION_PENALTY,
    TRAIN_AXIS_PROBS,
    SpotLocomotionEnv,
    build_training_model,
    sample_arm_pose,
    sample_command,
)

sb3 = pytest.importorskip("stable_baselines3")


def level_env(command) -> SpotLocomotionEnv:
    env = SpotLocomotionEnv(push=False)
    env.reset(seed=0, options={"command": command})
    d, io = env.data, env.io
    d.qpos[io.root_qpos + 3: io.root_qpos + 7] = [1, 0, 0, 0]  # facing +x
    mujoco.mj_forward(env.model, d)
    return env


def test_check_env_and_spaces():
    env = SpotLocomotionEnv()
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=1)
    assert obs.shape == (OBS_DIM,) and env.action_space.shape == (12,)
    assert env.decimation == 5, "50 Hz policy on the 0.004 s training physics"


def test_standing_still_does_not_fall_and_a_fall_terminates():
    env = level_env([0.0, 0.0, 0.0])
    for _ in range(100):  # 2 s at the stance
        _, _, terminated, truncated, _ = env.step(np.zeros(12))
        assert not terminated
    d, io = env.data, env.io
    d.qpos[io.root_qpos + 3: io.root_qpos + 7] = [np.cos(np.pi / 4), np.sin(np.pi / 4), 0, 0]  # on its side
    _, reward, terminated, truncated, info = env.step(np.zeros(12))
    assert terminated and not truncated and info["fallen"]
    assert reward <= TERMINATION_PENALTY + 1e-3 + max(REWARD_SCALES.values()) * 0.02 * 3


def test_truncation_after_the_episode_length():
    env = SpotLocomotionEnv(episode_seconds=0.2)
    env.reset(seed=0)
    out = [env.step(np.zeros(12)) for _ in range(10)]
    assert [o[3] for o in out] == [False] * 9 + [True]


def test_reward_terms_have_the_documented_signs():
    assert REWARD_SCALES["tracking_lin_vel"] > 0 and REWARD_SCALES["tracking_ang_vel"] > 0
    assert REWARD_SCALES["feet_air_time"] > 0
    assert all(v < 0 for k, v in REWARD_SCALES.items() if not k.startswith(("tracking", "feet_air")))
    env = level_env([0.5, 0.0, 0.0])
    rot, h = env.io.rotation(env.data), 0.43

    def total(lin, ang, action=None):
        action = np.zeros(12) if action is None else action
        terms = env._reward_terms(action, rot, np.asarray(lin, float), np.asarray(ang, float), h)
        return sum(REWARD_SCALES[k] * v for k, v in terms.items()), terms

    matching, t_match = total([0.5, 0, 0], [0, 0, 0])
    still, _t_still = total([0.0, 0, 0], [0, 0, 0])
    assert matching > still and t_match["tracking_lin_vel"] == pytest.approx(1.0)
    env.set_command([0.0, 0.0, 0.8])
    assert total([0, 0, 0], [0, 0, 0.8])[0] > total([0, 0, 0], [0, 0, 0])[0]  # yaw tracking
    assert total([0, 0, 0.3], [0, 0, 0.8])[0] < total([0, 0, 0], [0, 0, 0.8])[0]  # bouncing costs
    assert total([0, 0, 0], [0.5, 0, 0.8])[0] < total([0, 0, 0], [0, 0, 0.8])[0]  # rolling costs
    env.last_action = np.zeros(12)
    assert total([0, 0, 0], [0, 0, 0.8], np.ones(12))[1]["action_rate"] > 0


def test_training_checkpoints_resume_and_export(tmp_path):
    import gymnasium as gym
    from stable_baselines3.common.vec_env import VecNormalize

    import sg_bench  # noqa: F401
    from sg_bench.locomotion.checkpoints import latest_checkpoint, vecnormalize_path
    from sg_bench.locomotion.export import OutputExistsError, export
    from sg_bench.locomotion.train import train

    run = tmp_path / "run"
    kw = {"checkpoint_every": 128, "n_envs": 2, "n_steps": 64, "batch_size": 64, "episode_seconds": 1.0}
    model = train(256, run, **kw)
    assert model.num_timesteps == 256
    ckpt = latest_checkpoint(run)
    assert ckpt.name == "ppo_000000000256.zip" and vecnormalize_path(ckpt).exists()
    with open(vecnormalize_path(ckpt), "rb") as f:
        count_before = pickle.load(f).obs_rms.count
    rows = [json.loads(line) for line in (run / "progress.jsonl").read_text().splitlines()]
    assert [r["timesteps"] for r in rows] == [128, 256] and all("lin_vel_error" in r for r in rows)

    model = train(384, run, **kw)  # a rerun picks up the latest checkpoint
    assert model.num_timesteps == 384 and latest_checkpoint(run).name == "ppo_000000000384.zip"
    with open(vecnormalize_path(latest_checkpoint(run)), "rb") as f:
        count_after = pickle.load(f).obs_rms.count
    assert count_after >= count_before + 128 - 1, "VecNormalize stats were restored, not restarted"
    rows = [json.loads(line) for line in (run / "progress.jsonl").read_text().splitlines()]
    assert [r["timesteps"] for r in rows] == [128, 256, 384]
    stages = [json.loads(line) for line in (run / "stages.jsonl").read_text().splitlines()]
    assert [s["timesteps"] for s in stages] == [0, 256], "each start records the MDP it trains"
    assert stages[1]["resumed_from"].endswith("ppo_000000000256.zip")
    assert stages[1]["env"]["reward_scales"] == REWARD_SCALES

    # The numpy policy reproduces SB3's deterministic action on the same normalised observation.
    out = export(latest_checkpoint(run), vecnormalize_path(latest_checkpoint(run)), tmp_path / "policy.npz")
    policy = LocomotionPolicy(out)
    assert [st["timesteps"] for st in policy.training_stages] == [0, 256]
    assert policy.meta["checkpoint"] == "ppo_000000000384.zip" and policy.meta["num_timesteps"] == 384
    with open(vecnormalize_path(latest_checkpoint(run)), "rb") as f:
        vn: VecNormalize = pickle.load(f)
    env = SpotLocomotionEnv()
    obs = np.stack([env.reset(seed=s)[0] for s in range(5)])
    obs_norm = vn.normalize_obs(obs)
    np.testing.assert_allclose(policy.normalize(obs), obs_norm, atol=1e-4)
    sb3_action, _ = model.predict(obs_norm, deterministic=True)
    np.testing.assert_allclose(np.stack([policy.act_normalized(o) for o in obs_norm]), sb3_action, atol=1e-4)
    assert out.stat().st_size < 1_000_000

    # A second export to the same file is refused unless asked; a task env runs the file through its kwarg.
    with pytest.raises(OutputExistsError, match="--overwrite"):
        export(latest_checkpoint(run), vecnormalize_path(latest_checkpoint(run)), out)
    task = gym.make("sg_bench/ThrowTrash-v0", base_controller="learned", locomotion_policy=str(out),
                    obs_mode="state").unwrapped
    assert task.base.policy.meta["checkpoint"] == "ppo_000000000384.zip"


def test_commands_and_arm_poses_stay_in_the_tasks_limits():
    rng = np.random.default_rng(0)
    cmds = np.array([sample_command(rng, TRAIN_AXIS_PROBS) for _ in range(3000)])
    speed = np.hypot(cmds[:, 0], cmds[:, 1])
    assert speed.max() <= MAX_SPEED + 1e-9 and speed.max() > 0.95 * MAX_SPEED
    assert np.all(np.abs(cmds[:, 2]) <= 1.0) and np.mean(np.all(cmds == 0, axis=1)) > 0.1
    model = build_training_model()
    low = np.array([model.joint("spot/" + j).range[0] for j in ARM_JOINTS])
    high = np.array([model.joint("spot/" + j).range[1] for j in ARM_JOINTS])
    poses = np.array([sample_arm_pose(rng, carry_prob=0.5) for _ in range(500)])
    assert np.all(poses >= low) and np.all(poses <= high)
    carried = np.all(np.abs(poses - ARM_CARRY) <= ARM_CARRY_JITTER, axis=1)
    assert 0.35 < carried.mean() < 0.65


@pytest.mark.skipif(not SHIPPED_POLICY.exists(), reason="no trained policy shipped yet")
def test_shipped_policy_stands_and_walks_in_a_task_env():
    import gymnasium as gym

    import sg_bench  # noqa: F401

    env = gym.make("sg_bench/ThrowTrash-v0", base_controller="learned", obs_mode="state").unwrapped
    env.reset(seed=0)
    arm = env.data.ctrl[env.arm_act].copy()

    def act(vx=0.0, vy=0.0, wz=0.0, mode=0.0):
        return np.concatenate([[vx, vy, wz], arm, [1.0, mode]]).astype(np.float32)

    for _ in range(15):  # 1.5 s manipulation hold: stands still
        env.step(act(mode=1.0))
    pose = env.base.pose(env.data)
    assert np.linalg.norm(pose[:2]) < 0.1 and env.data.body("spot/body").xpos[2] > 0.35
    for _ in range(20):  # 2 s at 0.5 x 0.8 = 0.4 m/s forward
        env.step(act(vx=0.5))
    x, _y, _ = env.base.pose(env.data)
    assert 0.4 < x - pose[0] < 1.2 and env.data.body("spot/body").xpos[2] > 0.35


def test_export_never_overwrites_the_shipped_policy_unasked(tmp_path, capsys):
    """`python -m sg_bench.locomotion.export` needs --out, and refuses the shipped file without --overwrite."""
    from sg_bench.locomotion.export import main

    before = SHIPPED_POLICY.read_bytes()
    with pytest.raises(SystemExit) as exit_:
        main(["--run-dir", str(tmp_path)])  # the README's old command: no --out
    assert exit_.value.code == 2 and "--out" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="ships with sg_bench.*--overwrite"):
        main(["--run-dir", str(tmp_path), "--out", str(SHIPPED_POLICY)])
    with pytest.raises(SystemExit, match="no checkpoint in"):
        main(["--run-dir", str(tmp_path), "--out", str(tmp_path / "p.npz")])
    assert SHIPPED_POLICY.read_bytes() == before and not (tmp_path / "p.npz").exists()
