"""SpotLocomotionEnv: velocity-command locomotion for Spot-with-arm, after Rudin et al. (legged_gym).

**Robot and physics.** The Menagerie Spot-with-arm (`add_spot(base="learned")`: free joint, only the feet of
the legs collide) on a flat floor. Training drops every other robot collision (body, arm) for speed: the body
touching the floor means a fall anyway. Sim dt 0.004 s, implicitfast, pyramidal cones, impratio 1; the policy
runs at 50 Hz (`POLICY_DT`), so the decimation is ``POLICY_DT / dt`` (5 here, 10 in the task envs' 0.002 s).
Legs and arm are the model's own position servos (kp 500, kv 40).

**Observation and action**: those of `sg_bench.envs.robots.spot_legs` (`SpotLegIO`: 54 observations, 12 leg
targets around the stance at 50 Hz), which the task envs' learned base uses too; training imports the robot
layer, never the reverse.

**Commands.** Body-frame (vx, vy, wz) within the Spot tasks' limits (`BASE_LIMITS`: planar speed at most
0.8 m/s, `MAX_SPEED`; |wz| at most 1.0 rad/s), resampled every `command_period` seconds (training: 2.5 s, so
each 10 s episode has three abrupt changes, turning reversals among them): zero with probability 0.15, one axis only
(forward/lateral translation or yaw, as the tasks mostly command; yaw 45 %, vx 30 %, vy 25 % of these in
training) with probability 0.45, otherwise (vx, vy) uniform in the 0.8 m/s disc and wz uniform.

**Arm.** The arm stays on its PD servos: a random pose at reset (stowed 30 % of the time; in training 20 % are
a jittered carrying pose, `ARM_CARRY`, the gripper held ahead at 1 m as the Spot experts carry an object), and
at each command resample it moves to a new random pose over 1 s with probability 0.5, so the robot walks and
stands with the arm anywhere.

**Randomisation.** Foot friction 0.4-1.2, small initial joint / velocity noise, random yaw, occasional pushes;
with ``task_physics_prob`` > 0 (the training default 0.25; the shipped policy's last stage trained on 1.0) an
episode runs on the task envs' physics instead (dt 0.002, elliptic cones, impratio 100), which the policy must
also walk on.

**Termination.** A fall: the base below `FALL_HEIGHT` or tilted by more than ~53 degrees (`FALL_UPRIGHT`).
Episodes are truncated after `episode_seconds` (10 s for training, 20 s for the benchmark).

**Rewards.** `REWARD_SCALES` (below) documents every term; each is multiplied by its scale and by the policy
dt, their sum is clipped at zero (legged_gym's ``only_positive_rewards``), and `TERMINATION_PENALTY` is added
on a fall.
"""

from __future__ import annotations

import warnings
from typing import ClassVar

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from sg_bench.envs.robots.spot import ARM_STOW, BASE_LIMITS, LEG_STANCE, MAX_SPEED, STANCE_HEIGHT, add_spot
from sg_bench.envs.robots.spot_legs import ACTION_CLIP, OBS_DIM, POLICY_DT, SpotLegIO
from sg_bench.envs.spot.base import SpotEnv

SIM_DT = 0.004
TASK_DT = SpotEnv.physics_timestep
FALL_HEIGHT = 0.25
FALL_UPRIGHT = 0.6  # cos of the tilt below which the robot has fallen
FOOT_RADIUS = 0.036
FEET = ("FL", "FR", "HL", "HR")
ARM_POSE_LOW = np.array([-1.6, -3.1, 0.3, -1.6, -1.6, -1.6])
ARM_POSE_HIGH = np.array([1.6, 0.0, 3.1, 1.6, 1.6, 1.6])
ARM_CARRY = np.array([0.1, -2.22, 1.59, 0.0, 1.65, 0.0])  # the Spot experts' carrying pose (grip 0.35 m ahead, 1 m up)
ARM_CARRY_JITTER = np.array([0.3, 0.25, 0.25, 0.2, 0.15, 1.0])
TRAIN_CARRY_PROB = 0.2

CONTACT_HEIGHT = 0.03  # foot centre height below which a foot is in contact (the soft feet sink ~2 cm standing)
BASE_HEIGHT_TARGET = 0.43  # standing base height on the soft feet
TRACKING_SIGMA = 0.15
AIR_TIME_TARGET = 0.2  # s: feet_air_time pays (air time - this) on touchdown
TERMINATION_PENALTY = -2.0

REWARD_SCALES: dict[str, float] = {
    # term: scale      (sign: + rewarded, - penalised; formula in `SpotLocomotionEnv._reward_terms`)
    "tracking_lin_vel": 1.5,   # exp(-|cmd_xy - v_xy|^2 / sigma), body frame
    "tracking_ang_vel": 1.5,   # exp(-(cmd_wz - wz)^2 / sigma)
    "lin_vel_z": -2.0,         # vz^2: no bouncing
    "ang_vel_xy": -0.05,       # |w_xy|^2: no rolling / pitching rates
    "orientation": -5.0,       # |g_xy|^2: gravity in the body frame, keep the base level
    "base_height": -20.0,      # (z - BASE_HEIGHT_TARGET)^2
    "torques": -2e-6,          # sum tau^2 over the leg servos
    "dof_acc": -2.5e-8,        # sum qacc^2 over the leg joints
    "action_rate": -0.005,     # |a - a_prev|^2
    "feet_air_time": 1.0,      # sum over touchdowns of (air time - AIR_TIME_TARGET), only while commanded to move
    "feet_slip": -0.02,        # sum over feet in contact of |v_foot_xy|^2
    "stand_still": -0.5,       # sum |q - q_stance| while the command is zero
    "joint_deviation": -0.05,  # sum (q - q_stance)^2: keep a Spot-like posture
}


def build_training_model(sim_dt: float = SIM_DT) -> mujoco.MjModel:
    spec = mujoco.MjSpec()
    spec.option.timestep = sim_dt
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    spec.option.impratio = 1.0
    spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.1])
    spec.worldbody.add_light(pos=[0, 0, 4], dir=[0, 0, -1])
    spec.option.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    add_spot(spec, base="learned", prefix="spot/")
    with warnings.catch_warnings():  # "attach conflict": the parent's options win, as intended
        warnings.simplefilter("ignore")
        model = spec.compile()
    feet = {model.geom("spot/" + f).id for f in FEET}
    for g in range(model.ngeom):
        if model.geom_bodyid[g] != 0 and g not in feet:
            model.geom_contype[g] = model.geom_conaffinity[g] = 0
    return model


AXIS_PROBS = (1 / 3, 1 / 3, 1 / 3)  # vx, vy, wz among one-axis commands (the benchmark's draw)
TRAIN_AXIS_PROBS = (0.3, 0.25, 0.45)  # training oversamples turning on the spot, the hardest of the three


def sample_command(rng: np.random.Generator, axis_probs=AXIS_PROBS) -> np.ndarray:
    u = rng.uniform()
    if u < 0.15:
        return np.zeros(3)
    if u < 0.6:
        cmd = np.zeros(3)
        axis = rng.choice(3, p=axis_probs)
        cmd[axis] = rng.choice([-1.0, 1.0]) * rng.uniform(0.1, 1.0) * BASE_LIMITS[axis]
        return cmd
    r, phi = MAX_SPEED * np.sqrt(rng.uniform()), rng.uniform(-np.pi, np.pi)
    return np.array([r * np.cos(phi), r * np.sin(phi), rng.uniform(-BASE_LIMITS[2], BASE_LIMITS[2])])


def sample_arm_pose(rng: np.random.Generator, carry_prob: float = 0.0) -> np.ndarray:
    """Stowed (30 %), the jittered carrying pose (`carry_prob`), otherwise uniform in the joint box."""
    u = rng.uniform()
    if u < 0.3:
        return ARM_STOW.copy()
    if u < 0.3 + carry_prob:
        return ARM_CARRY + rng.uniform(-ARM_CARRY_JITTER, ARM_CARRY_JITTER)
    return rng.uniform(ARM_POSE_LOW, ARM_POSE_HIGH)


class SpotLocomotionEnv(gym.Env):
    """Velocity-command locomotion of Spot-with-arm; see the module docstring for the MDP."""

    metadata: ClassVar[dict] = {"render_modes": []}

    def __init__(self, *, episode_seconds: float = 10.0, command_period: float = 5.0, push: bool = True,
                 sim_dt: float = SIM_DT, task_physics_prob: float = 0.0):
        self.model = build_training_model(sim_dt)
        self.sim_dt = sim_dt
        self.task_physics_prob = task_physics_prob
        self.data = mujoco.MjData(self.model)
        self.io = SpotLegIO(self.model)
        self.decimation = self.io.decimation
        self.max_steps = round(episode_seconds / POLICY_DT)
        self.command_steps = round(command_period / POLICY_DT)
        self.push = push
        self.feet = np.array([self.model.geom("spot/" + f).id for f in FEET])
        self.base_body = self.model.body("spot/body").id
        self.observation_space = spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)
        self.action_space = spaces.Box(-ACTION_CLIP, ACTION_CLIP, (12,), np.float32)
        self.command = np.zeros(3)
        self.last_action = np.zeros(12)
        self.air_time = np.zeros(4)
        self.arm_from = self.arm_to = ARM_STOW.copy()
        self.arm_t = 1.0
        self.t = 0
        self._foot_pos = np.zeros((4, 3))

    # ----------------------------------------------------------------- reset
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng, m, d, io = self.np_random, self.model, self.data, self.io
        mujoco.mj_resetData(m, d)
        yaw = rng.uniform(-np.pi, np.pi)
        d.qpos[io.root_qpos: io.root_qpos + 3] = [0.0, 0.0, STANCE_HEIGHT + 0.02]
        d.qpos[io.root_qpos + 3: io.root_qpos + 7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
        d.qvel[io.root_dof: io.root_dof + 6] = rng.uniform(-0.1, 0.1, 6)
        d.qpos[io.leg_qpos] = LEG_STANCE + rng.uniform(-0.05, 0.05, 12)
        d.ctrl[io.leg_act] = LEG_STANCE
        arm = sample_arm_pose(rng, TRAIN_CARRY_PROB)
        d.qpos[io.arm_qpos] = arm
        d.ctrl[io.arm_act] = arm
        self.arm_from = self.arm_to = arm
        self.arm_t = 1.0
        m.geom_friction[self.feet, 0] = rng.uniform(0.4, 1.2)
        self.set_physics("task" if self.task_physics_prob > 0.0 and rng.uniform() < self.task_physics_prob
                         else "train")
        mujoco.mj_forward(m, d)
        self.command = (options or {}).get("command", sample_command(rng, TRAIN_AXIS_PROBS))
        self.command = np.asarray(self.command, dtype=np.float64)
        self.last_action = np.zeros(12)
        self.air_time[:] = 0.0
        self.t = 0
        self._foot_pos = d.geom_xpos[self.feet].copy()
        return self._obs(), {}

    def set_physics(self, which: str) -> None:
        """``"train"``: dt `sim_dt`, pyramidal cones, impratio 1; ``"task"``: the Spot tasks' dt 0.002, elliptic
        cones, impratio 100 (stiffer contacts: MuJoCo clamps the feet's solref time constant to 2 dt)."""
        m = self.model
        if which == "task":
            m.opt.timestep, m.opt.cone, m.opt.impratio = TASK_DT, mujoco.mjtCone.mjCONE_ELLIPTIC, 100.0
        else:
            m.opt.timestep, m.opt.cone, m.opt.impratio = self.sim_dt, mujoco.mjtCone.mjCONE_PYRAMIDAL, 1.0
        self.decimation = max(1, round(POLICY_DT / m.opt.timestep))

    def set_command(self, command) -> None:
        self.command = np.asarray(command, dtype=np.float64)

    def _obs(self) -> np.ndarray:
        return self.io.observation(self.data, self.command, self.last_action)

    # ------------------------------------------------------------------ step
    def step(self, action):
        m, d, io, rng = self.model, self.data, self.io, self.np_random
        action = np.clip(np.asarray(action, dtype=np.float64), -ACTION_CLIP, ACTION_CLIP)
        d.ctrl[io.leg_act] = io.targets(action)
        if self.arm_t < 1.0:
            self.arm_t = min(1.0, self.arm_t + POLICY_DT)
            d.ctrl[io.arm_act] = self.arm_from + self.arm_t * (self.arm_to - self.arm_from)
        mujoco.mj_step(m, d, nstep=self.decimation)
        self.t += 1

        rot = io.rotation(d)
        lin, ang = io.base_velocity(d, rot)
        height = d.qpos[io.root_qpos + 2]
        fallen = bool(height < FALL_HEIGHT or rot[2, 2] < FALL_UPRIGHT)
        terms = self._reward_terms(action, rot, lin, ang, height)
        reward = max(0.0, sum(REWARD_SCALES[k] * v for k, v in terms.items()) * POLICY_DT)
        if fallen:
            reward += TERMINATION_PENALTY
        info = {"lin_vel_error": float(np.linalg.norm(self.command[:2] - lin[:2])),
                "ang_vel_error": float(abs(self.command[2] - ang[2])), "fallen": fallen}
        self.last_action = action

        if self.t % self.command_steps == 0:
            self.command = sample_command(rng, TRAIN_AXIS_PROBS)
            if rng.uniform() < 0.5:
                self.arm_to = sample_arm_pose(rng, TRAIN_CARRY_PROB)
                self.arm_from, self.arm_t = d.ctrl[io.arm_act].copy(), 0.0
        if self.push and rng.uniform() < POLICY_DT / 4.0:  # about one push every 4 s
            d.qvel[io.root_dof: io.root_dof + 2] += rng.uniform(-0.3, 0.3, 2)
        truncated = self.t >= self.max_steps and not fallen
        return self._obs(), float(reward), fallen, truncated, info

    def _reward_terms(self, action, rot, lin, ang, height) -> dict[str, float]:
        d, io = self.data, self.io
        cmd = self.command
        moving = float(np.linalg.norm(cmd) > 0.05)
        foot_pos = d.geom_xpos[self.feet]
        foot_vel = (foot_pos - self._foot_pos) / POLICY_DT
        self._foot_pos = foot_pos.copy()
        contact = foot_pos[:, 2] < CONTACT_HEIGHT
        first_contact = (self.air_time > 0.0) & contact
        air_reward = float(np.sum((self.air_time - AIR_TIME_TARGET) * first_contact))
        self.air_time = np.where(contact, 0.0, self.air_time + POLICY_DT)
        q = d.qpos[io.leg_qpos] - LEG_STANCE
        return {
            "tracking_lin_vel": float(np.exp(-np.sum((cmd[:2] - lin[:2]) ** 2) / TRACKING_SIGMA)),
            "tracking_ang_vel": float(np.exp(-(cmd[2] - ang[2]) ** 2 / TRACKING_SIGMA)),
            "lin_vel_z": float(lin[2] ** 2),
            "ang_vel_xy": float(ang[0] ** 2 + ang[1] ** 2),
            "orientation": float(rot[2, 0] ** 2 + rot[2, 1] ** 2),
            "base_height": float((height - BASE_HEIGHT_TARGET) ** 2),
            "torques": float(np.sum(d.actuator_force[io.leg_act] ** 2)),
            "dof_acc": float(np.sum(d.qacc[io.leg_dof] ** 2)),
            "action_rate": float(np.sum((action - self.last_action) ** 2)),
            "feet_air_time": air_reward * moving,
            "feet_slip": float(np.sum(contact * np.sum(foot_vel[:, :2] ** 2, axis=1))),
            "stand_still": float(np.sum(np.abs(q))) * (1.0 - moving),
            "joint_deviation": float(np.sum(q ** 2)),
        }
