"""Random access to training windows of an episode store (the sampler of Diffusion Policy, crash-safe store).

A window starting at step ``s`` holds the observations of steps ``s .. s + n_obs_steps - 1`` and the actions of
steps ``s .. s + horizon - 1``; windows start from ``-(n_obs_steps - 1)`` to ``T - horizon + n_action_steps - 1``
and steps outside the episode repeat its first or last step (edge padding), as Diffusion Policy does.
Low-dimensional arrays are cached in memory; images are decoded once per episode and cached while they fit in
`cache_bytes` (a store larger than that is read slice by slice). Every read goes through
`EpisodeStore.read_array`, which checks the chunks it decodes against the checksums written with the episode
(a damaged episode raises `DamagedEpisodeError` naming it and the array instead of serving wrong data).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sg_bench.data.store import EPISODES, EpisodeStore, StoreError

LOWDIM_MAX_BYTES_PER_STEP = 4096


class EpisodeWindows:
    """Args:
        path: an episode store.
        obs_keys: observation arrays to return (e.g. ``("proprio", "wrist_rgb")``).
        horizon: action steps per window; n_obs_steps: observation steps; n_action_steps: steps executed.
        split: ``"episodes"`` (successful demos, the default) or ``"failures"``.
        cache_bytes: memory for decoded image arrays (default 4 GiB).
    """

    def __init__(self, path: str | Path, obs_keys=("proprio",), horizon: int = 16, n_obs_steps: int = 2,
                 n_action_steps: int = 8, split: str = EPISODES, action_key: str = "action",
                 cache_bytes: int = 4 << 30):
        if not 1 <= n_obs_steps <= horizon or not 1 <= n_action_steps <= horizon:
            raise ValueError(f"need 1 <= n_obs_steps ({n_obs_steps}), n_action_steps ({n_action_steps}) <= "
                             f"horizon ({horizon})")
        self.store = EpisodeStore(path)
        self.names = self.store.episodes(split)
        if not self.names:
            raise StoreError(f"{path} holds no episodes in {split!r}")
        self.split, self.obs_keys, self.action_key = split, tuple(obs_keys), action_key
        self.horizon, self.n_obs_steps, self.n_action_steps = horizon, n_obs_steps, n_action_steps
        self.lengths = np.array([self.store.episode_length(n, split) for n in self.names])
        written = {n: self.store.array_keys(n, split) for n in self.names}
        for key in (*self.obs_keys, action_key):
            lacking = [n for n in self.names if key not in written[n]]
            if len(lacking) == len(self.names):
                raise StoreError(f"{path}: no episode has an array {key!r}; arrays: {written[self.names[0]]}")
            if lacking:
                raise StoreError(f"{path}: episode(s) {lacking} in {split!r} have no array {key!r} (the others do): "
                                 f"they are damaged; move them aside with `sg-bench inspect {path} --verify "
                                 "--quarantine`, then rerun `sg-bench collect` to collect their seeds again")
        self._cache: dict[tuple[int, str], np.ndarray] = {}
        self.cache_bytes, self._cached_bytes = cache_bytes, 0
        self._lowdim = {k for k in (*self.obs_keys, action_key)
                        if self._step_bytes(self.names[0], k) <= LOWDIM_MAX_BYTES_PER_STEP}
        pad_before, pad_after = n_obs_steps - 1, n_action_steps - 1
        index = []
        for e, t in enumerate(self.lengths):
            for s in range(-pad_before, t - horizon + pad_after + 1):
                index.append((e, s))
        self.index = np.array(index, dtype=np.int64).reshape(-1, 2)

    def _step_bytes(self, name: str, key: str) -> int:
        layout = self.store.array_layout(name, key, self.split)
        return int(np.prod(layout["shape"][1:], dtype=np.int64)) * layout["dtype"].itemsize

    def __len__(self) -> int:
        return len(self.index)

    def _array(self, e: int, key: str, steps: np.ndarray) -> np.ndarray:
        if key in self._lowdim:
            if (e, key) not in self._cache:
                self._cache[(e, key)] = self.store.read_array(self.names[e], key, self.split)
            return self._cache[(e, key)][steps]
        cached = self._cache.get((e, key))
        if cached is not None:
            return cached[steps]
        nbytes = self._step_bytes(self.names[e], key) * int(self.lengths[e])
        if self._cached_bytes + nbytes <= self.cache_bytes:
            self._cache[(e, key)] = full = self.store.read_array(self.names[e], key, self.split)
            self._cached_bytes += nbytes
            return full[steps]
        lo, hi = int(steps.min()), int(steps.max()) + 1
        block = self.store.read_array(self.names[e], key, self.split, slice(lo, hi))
        return block[steps - lo]

    def __getitem__(self, i: int) -> dict[str, np.ndarray]:
        """Observations (n_obs_steps, ...) per obs key and ``action`` (horizon, A)."""
        e, s = self.index[i]
        t = self.lengths[e]
        obs_steps = np.clip(np.arange(s, s + self.n_obs_steps), 0, t - 1)
        act_steps = np.clip(np.arange(s, s + self.horizon), 0, t - 1)
        out = {k: self._array(e, k, obs_steps) for k in self.obs_keys}
        out[self.action_key] = self._array(e, self.action_key, act_steps)
        return out

    def stats(self, keys=None) -> dict[str, dict[str, np.ndarray]]:
        """min / max / mean / std per dimension of low-dimensional arrays over every episode of the split."""
        out = {}
        for key in keys or sorted(self._lowdim):
            data = np.concatenate([self.store.read_array(n, key, self.split) for n in self.names]).astype(np.float64)
            data = data.reshape(len(data), -1)
            out[key] = {"min": data.min(0), "max": data.max(0), "mean": data.mean(0), "std": data.std(0)}
        return out
