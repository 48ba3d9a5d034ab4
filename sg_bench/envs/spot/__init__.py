"""The Spot mobile-manipulation suite (tasks are added in `sg_bench.envs.spot.*` one file each)."""
