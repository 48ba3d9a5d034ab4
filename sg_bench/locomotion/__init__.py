"""Training of Spot's learned locomotion. What the task envs run (the numpy policy `LocomotionPolicy`
and the leg I/O `SpotLegIO`) lives in `sg_bench.envs.robots.spot_legs`; this package imports it, never the
reverse.

- `sg_bench.locomotion.env`: `SpotLocomotionEnv` (gymnasium) and the reward terms (`REWARD_SCALES`, documented
  in one place).
- `sg_bench.locomotion.train`: stable-baselines3 PPO training, resumable (needs the ``locomotion`` extra).
- `sg_bench.locomotion.export`: SB3 checkpoint + VecNormalize stats -> an ``.npz`` policy file.
- `sg_bench.locomotion.checkpoints`: the run directory's checkpoint names.
"""
