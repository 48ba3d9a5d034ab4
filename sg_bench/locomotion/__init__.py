"""Learned low-level locomotion for Spot (issue 4): a legged_gym-style MDP, PPO training, numpy inference.

- `sg_bench.locomotion.env`: `SpotLocomotionEnv` (gymnasium) and the reward terms (`REWARD_SCALES`, documented
  in one place) plus the observation builder shared with the task envs' ``"learned"`` base controller.
- `sg_bench.locomotion.policy`: `LocomotionPolicy`, numpy-only inference of the exported ``.npz`` file.
- `sg_bench.locomotion.train`: stable-baselines3 PPO training, resumable (needs the ``locomotion`` extra).
- `sg_bench.locomotion.export`: SB3 checkpoint + VecNormalize stats -> the ``.npz`` file that ships.
"""
