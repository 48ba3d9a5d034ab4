"""Velocity tracking and falls of the learned Spot locomotion policy, with random arm poses.

    python benchmarks/locomotion.py [--episodes 100] [--seconds 20] [--physics task|train] [--policy PATH]

``--physics task`` (default) runs the shipped policy as the tasks use it: a `SpotEnv` (10 Hz control, physics
dt 0.002, elliptic cones, the policy at 50 Hz inside each step) on a bare floor with ``base_controller=
"learned"``, commanded through the env's action. ``--physics train`` runs it in the training env instead.
Each episode starts with a random arm pose (stowed 30 % of the time, as in training) and gets a new random
command every 5 s: zero, one axis only (vx, vy or wz), or all three, within the tasks' limits (planar speed
at most 0.8 m/s, |wz| at most 1.0 rad/s).

Prints: velocity-tracking error, measured 1 s after each command change, as the mean over control steps of
|cmd_xy - v_xy| (m/s) and |cmd_wz - wz| (rad/s) (instantaneous, gait oscillation included) and as the error of
each command segment's mean velocity; the fall rate (base below 0.25 m or tilted > 53 deg) over the
episodes; and the raw ``mj_step`` rate of the same model against the rate with the policy in the loop.
Targets (issue 4): < 0.1 m/s and < 0.15 rad/s, no falls.
"""

from __future__ import annotations

import argparse
import platform
import time

import mujoco
import numpy as np

from sg_bench.argtypes import non_negative_int, positive_float, positive_int
from sg_bench.envs.robots.spot import BASE_LIMITS
from sg_bench.envs.robots.spot_legs import POLICY_DT, SHIPPED_POLICY, LocomotionPolicy
from sg_bench.envs.spot.base import SpotEnv
from sg_bench.locomotion.env import FALL_HEIGHT, FALL_UPRIGHT, SpotLocomotionEnv, sample_arm_pose, sample_command


class SpotFloor(SpotEnv):
    """Spot on a bare floor (a benchmark scene, not a task)."""

    subtask_names = ("never",)

    def _build_room(self, spec) -> None:
        pass

    def _initialize_episode(self) -> None:
        self._reset_robot()

    def _evaluate(self) -> np.ndarray:
        return np.array([False])


def fallen(height: float, up_z: float) -> bool:
    return bool(height < FALL_HEIGHT or up_z < FALL_UPRIGHT)


def run_task(episodes: int, seconds: float, command_period: float, settle: float, seed: int, policy_path):
    env = SpotFloor(base_controller="learned", obs_mode="state", terminate_on_success=False,
                    locomotion_policy=policy_path)
    rng = np.random.default_rng(seed)
    per_segment = round(command_period * env.control_hz)
    skip = round(settle * env.control_hz)
    steps = round(seconds * env.control_hz)
    lin_err, ang_err, seg_lin, seg_ang, falls = [], [], [], [], 0
    t0, n_steps = time.perf_counter(), 0
    for ep in range(episodes):
        env.reset(seed=seed + ep)
        arm = sample_arm_pose(rng)
        env.data.qpos[env.arm_qpos] = arm
        env.data.ctrl[env.arm_act] = arm
        mujoco.mj_forward(env.model, env.data)
        vel = []
        for t in range(steps):
            if t % per_segment == 0:
                cmd = sample_command(rng)
                vel = []
            action = np.concatenate([cmd / BASE_LIMITS, arm, [1.0, 0.0]]).astype(np.float32)
            env.step(action)
            n_steps += 1
            rot = env.base.io.rotation(env.data)
            if fallen(env.data.qpos[env.base.io.root_qpos + 2], rot[2, 2]):
                falls += 1
                break
            if t % per_segment >= skip:
                v = env.base.velocity(env.data)
                vel.append(v)
                lin_err.append(np.linalg.norm(cmd[:2] - v[:2]))
                ang_err.append(abs(cmd[2] - v[2]))
            if t % per_segment == per_segment - 1 and vel:
                mean = np.mean(vel, axis=0)
                seg_lin.append(np.linalg.norm(cmd[:2] - mean[:2]))
                seg_ang.append(abs(cmd[2] - mean[2]))
    rate = n_steps / (time.perf_counter() - t0)
    # Raw physics of the same model: as many mj_steps per control step as the env does.
    env.reset(seed=seed)
    m, d = env.model, env.data
    t0 = time.perf_counter()
    for _ in range(100):
        mujoco.mj_step(m, d, nstep=env.n_substeps)
    raw = 100 / (time.perf_counter() - t0)
    return {"lin": lin_err, "ang": ang_err, "seg_lin": seg_lin, "seg_ang": seg_ang, "falls": falls, "rate": rate,
            "raw": raw, "unit": "control steps (0.1 s)"}


def run_train(episodes: int, seconds: float, command_period: float, settle: float, seed: int, policy_path):
    policy = LocomotionPolicy(policy_path or SHIPPED_POLICY)
    env = SpotLocomotionEnv(episode_seconds=seconds, command_period=1e9, push=False)
    rng = np.random.default_rng(seed)
    per_segment = round(command_period / POLICY_DT)
    skip = round(settle / POLICY_DT)
    lin_err, ang_err, seg_lin, seg_ang, falls = [], [], [], [], 0
    t0, n_steps = time.perf_counter(), 0
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        vel = []
        for t in range(env.max_steps):
            if t % per_segment == 0:
                cmd = sample_command(rng)
                env.set_command(cmd)
                obs = env._obs()
                vel = []
            obs, _, terminated, truncated, info = env.step(policy(obs))
            n_steps += 1
            if terminated:
                falls += 1
                break
            if t % per_segment >= skip:
                lin, ang = env.io.base_velocity(env.data)
                v = np.array([lin[0], lin[1], ang[2]])
                vel.append(v)
                lin_err.append(info["lin_vel_error"])
                ang_err.append(info["ang_vel_error"])
            if t % per_segment == per_segment - 1 and vel:
                mean = np.mean(vel, axis=0)
                seg_lin.append(np.linalg.norm(cmd[:2] - mean[:2]))
                seg_ang.append(abs(cmd[2] - mean[2]))
            if truncated:
                break
    rate = n_steps / (time.perf_counter() - t0)
    env.reset(seed=seed)
    t0 = time.perf_counter()
    for _ in range(500):
        mujoco.mj_step(env.model, env.data, nstep=env.decimation)
    raw = 500 / (time.perf_counter() - t0)
    return {"lin": lin_err, "ang": ang_err, "seg_lin": seg_lin, "seg_ang": seg_ang, "falls": falls, "rate": rate,
            "raw": raw, "unit": "policy steps (0.02 s)"}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=positive_int, default=100)
    p.add_argument("--seconds", type=positive_float, default=20.0)
    p.add_argument("--command-period", type=positive_float, default=5.0)
    p.add_argument("--settle", type=float, default=1.0, help="s after each command change before measuring")
    p.add_argument("--physics", choices=("task", "train"), default="task")
    p.add_argument("--policy", default=None, help="an exported .npz (default: the shipped one)")
    p.add_argument("--seed", type=non_negative_int, default=0)
    args = p.parse_args(argv)
    run = run_task if args.physics == "task" else run_train
    r = run(args.episodes, args.seconds, args.command_period, args.settle, args.seed, args.policy)
    print(f"Spot learned locomotion, physics={args.physics}, {args.episodes} episodes x {args.seconds:g} s, "
          f"command every {args.command_period:g} s, measured {args.settle:g} s after each change "
          f"({platform.processor() or platform.machine()}, one process)")
    print(f"  tracking error, per step      : {np.mean(r['lin']):.3f} m/s   {np.mean(r['ang']):.3f} rad/s"
          f"   (median {np.median(r['lin']):.3f} m/s, {np.median(r['ang']):.3f} rad/s)")
    if r["seg_lin"]:
        print(f"  tracking error, segment means : {np.mean(r['seg_lin']):.3f} m/s   {np.mean(r['seg_ang']):.3f} rad/s"
              f"   ({len(r['seg_lin'])} command segments)")
    print(f"  falls                         : {r['falls']} / {args.episodes} episodes "
          f"({100.0 * r['falls'] / args.episodes:.1f} %)")
    print(f"  speed                         : {r['rate']:.0f} {r['unit']}/s with the policy, raw mj_step "
          f"{r['raw']:.0f}/s of the same model ({r['rate'] / r['raw']:.2f}x)")
    ok = np.mean(r["lin"]) < 0.1 and np.mean(r["ang"]) < 0.15 and r["falls"] == 0
    print(f"  targets (< 0.1 m/s, < 0.15 rad/s per step, no falls): {'met' if ok else 'NOT met'}")


if __name__ == "__main__":
    main()
