"""Offline scene graphs of stored episodes (sg_bench.data.graph_cache): equal to the online wrapper's
observations, modes derived at load equal to the wrapper's own, one cache per config, atomic files."""

from __future__ import annotations

import dataclasses
import os

import gymnasium as gym
import numpy as np
import pytest

import sg_bench  # noqa: F401
from sg_bench.data.collect import collect
from sg_bench.data.graph_cache import CACHE_DIR, GraphConfig, build_graph_cache, cache_dir, graph_episode
from sg_bench.data.store import EpisodeStore
from sg_bench.wrappers import SceneGraphObservation, derive_mode
from sg_bench.wrappers.graph_core import GRAPH_KEYS

ENV, SIZE = "sg_bench/PineappleBowl-v0", 48
MODE_STEPS = 40
"""The mode tests replay this many steps online (the bowl leaves the view at about step 25)."""
MODES = {"memory": {}, "visible_objects": {"memory": False}, "no_3d": {"drop": ("centroid",)},
         "no_locations": {"drop": ("centroid", "bbox")}}


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    path = tmp_path_factory.mktemp("graphs") / "pineapple"
    collect(ENV, 2, path, image_size=SIZE, progress=False)
    return path


def online(store_path, name, config, steps=None):
    """The wrapper's graph observations (T, ...) on the episode's seed and stored actions (the first `steps`)."""
    st = EpisodeStore(store_path)
    seed = int(st.open_episode(name).attrs["seed"])
    actions = st.read_array(name, "action")[:steps]
    env = SceneGraphObservation.from_config(gym.make(ENV, image_size=SIZE), config, keep_original=False)
    obs, _ = env.reset(seed=seed)
    steps = [obs]
    for action in actions[:-1]:
        obs, *_ = env.step(action)
        steps.append(obs)
    env.close()
    return {k: np.stack([o[k] for o in steps]) for k in steps[0]}


def test_offline_graph_equals_the_online_wrapper(store):
    config = GraphConfig()
    names = EpisodeStore(store).episodes()
    assert len(names) == 2
    for name in names:
        offline = graph_episode(store, name, config)
        live = online(store, name, config)
        assert sorted(offline) == sorted(live) == sorted(["sg_root_crop", "sg_node_crop", *GRAPH_KEYS])
        for key in live:
            assert offline[key].dtype == live[key].dtype, key
            np.testing.assert_array_equal(offline[key], live[key], err_msg=f"{name}/{key}")
        # The episode exercises memory: the bowl is remembered while out of view.
        out_of_view = (offline["sg_node_mask"] == 1) & (offline["sg_node_visible"] == 0)
        assert out_of_view.any() and offline["sg_node_mask"].sum(axis=1).max() == 2


def test_fused_centroids_offline_equal_the_online_wrapper_under_their_own_key(store):
    fused = GraphConfig(centroid="fused")
    assert cache_dir(store, GraphConfig(centroid="frame")) == cache_dir(store, GraphConfig()), \
        "the default leaves the key of caches built before the option"
    name = EpisodeStore(store).episodes()[0]
    offline = graph_episode(store, name, fused)
    assert cache_dir(store, fused) != cache_dir(store, GraphConfig())
    assert '"centroid": "fused"' in (cache_dir(store, fused) / "config.json").read_text()
    live = online(store, name, fused)
    for key in live:
        np.testing.assert_array_equal(offline[key], live[key], err_msg=key)
    frame = graph_episode(store, name, GraphConfig())
    assert not np.array_equal(frame["sg_node_centroid"], offline["sg_node_centroid"])
    for key in live:  # the estimator changes the centroids only
        if key != "sg_node_centroid":
            np.testing.assert_array_equal(frame[key], offline[key], err_msg=key)


def test_a_new_version_of_the_fused_estimator_gets_its_own_cache(store, monkeypatch):
    fused, frame = cache_dir(store, GraphConfig(centroid="fused")), cache_dir(store, GraphConfig())
    monkeypatch.setattr("sg_bench.wrappers.perception.fusion.VERSION", 999)
    assert cache_dir(store, GraphConfig(centroid="fused")) != fused, "graphs of the old estimator are not served"
    assert cache_dir(store, GraphConfig()) == frame, "the frame estimator's caches keep their key"


def test_noisy_graphs_offline_equal_the_online_wrapper_drawn_from_the_episode_seed(store):
    noisy = GraphConfig(noise="realistic")
    assert cache_dir(store, GraphConfig(noise="oracle", noise_seed=0)) == cache_dir(store, GraphConfig()), \
        "the default leaves the key of caches built before the option"
    assert cache_dir(store, noisy) != cache_dir(store, GraphConfig())
    assert cache_dir(store, noisy) != cache_dir(store, GraphConfig(noise="realistic", noise_seed=1))
    names = EpisodeStore(store).episodes()
    for name in names:
        offline = graph_episode(store, name, noisy)
        live = online(store, name, noisy)
        for key in live:
            np.testing.assert_array_equal(offline[key], live[key], err_msg=f"{name}/{key}")
    clean = graph_episode(store, names[0], GraphConfig())
    noisy0 = graph_episode(store, names[0], noisy)
    assert noisy0["sg_node_visible"].sum() < clean["sg_node_visible"].sum(), "missed and late detections"
    both = (clean["sg_node_mask"] > 0) & (noisy0["sg_node_mask"] > 0)
    assert not np.allclose(clean["sg_node_centroid"][both], noisy0["sg_node_centroid"][both])


@pytest.mark.parametrize("mode", [m for m in MODES if m != "memory"])
def test_each_mode_derived_at_load_equals_the_wrappers_own(store, mode):
    name = EpisodeStore(store).episodes()[0]
    config = GraphConfig(**MODES[mode])
    assert cache_dir(store, config) == cache_dir(store, GraphConfig()), "modes share the memory graph's cache"
    offline = graph_episode(store, name, config)
    live = online(store, name, config, steps=MODE_STEPS)
    offline = {k: v[:MODE_STEPS] for k, v in offline.items()}
    for key in live:
        np.testing.assert_array_equal(offline[key], live[key], err_msg=f"{mode}/{key}")
    memory = {k: v[:MODE_STEPS] for k, v in graph_episode(store, name, GraphConfig()).items()}
    changed = [k for k in live if not np.array_equal(memory[k], offline[k])]
    assert changed, f"{mode} must differ from the memory graph somewhere"
    for key, value in derive_mode(memory, **MODES[mode]).items():
        np.testing.assert_array_equal(value, offline[key])


def test_another_config_is_another_cache(store):
    base = GraphConfig()
    folders = {cache_dir(store, c) for c in (base, dataclasses.replace(base, tau_m=0.6),
                                             dataclasses.replace(base, max_nodes=4),
                                             dataclasses.replace(base, crop_size=16))}
    assert len(folders) == 4 and all(f.parent == store / CACHE_DIR for f in folders)
    small = GraphConfig(max_nodes=4, crop_size=16)
    name = EpisodeStore(store).episodes()[0]
    arrays = graph_episode(store, name, small)
    assert arrays["sg_node_crop"].shape[1:] == (4, 16, 16, 3)
    assert graph_episode(store, name, base)["sg_node_crop"].shape[1:] == (8, 32, 32, 3)
    assert (cache_dir(store, small) / f"{name}.npz").is_file() and (cache_dir(store, base) / f"{name}.npz").is_file()
    assert '"max_nodes": 4' in (cache_dir(store, small) / "config.json").read_text()


def test_build_is_resumable_and_a_half_written_file_is_never_read(store, monkeypatch):
    config = GraphConfig(tau_m=0.4)  # a cache of its own
    names = EpisodeStore(store).episodes()
    first = build_graph_cache(store, config)
    assert first["built"] == 2 and first["cached"] == 0 and first["episodes"] == 2
    folder = cache_dir(store, config)
    good = {n: graph_episode(store, n, config) for n in names}
    stamp = {n: os.stat(folder / f"{n}.npz").st_mtime_ns for n in names}
    again = build_graph_cache(store, config)
    assert again["built"] == 0 and again["cached"] == 2
    assert all(os.stat(folder / f"{n}.npz").st_mtime_ns == stamp[n] for n in names), "cached files are kept"

    # A killed writer's temporary file is ignored; a truncated final file is rebuilt, not served.
    dead_pid = 4194305  # above Linux's largest pid: a writer that is gone
    (folder / f".tmp-{names[0]}-{dead_pid}.npz").write_bytes(b"PK\x03\x04 half")
    blob = (folder / f"{names[1]}.npz").read_bytes()
    (folder / f"{names[1]}.npz").write_bytes(blob[: len(blob) // 2])
    summary = build_graph_cache(store, config)
    assert summary["built"] == 1 and summary["removed_tmp"] == 1
    assert not (folder / f".tmp-{names[0]}-{dead_pid}.npz").exists()
    for n in names:
        for key, value in graph_episode(store, n, config).items():
            np.testing.assert_array_equal(value, good[n][key])

    # A crash while writing leaves no final file behind (and no temporary one).
    (folder / f"{names[0]}.npz").unlink()

    def crash(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez_compressed", crash)
    with pytest.raises(OSError, match="disk full"):
        graph_episode(store, names[0], config)
    assert not (folder / f"{names[0]}.npz").exists()
    assert not [p for p in folder.iterdir() if p.name.startswith(f".tmp-{names[0]}-{os.getpid()}")]
    monkeypatch.undo()
    np.testing.assert_array_equal(graph_episode(store, names[0], config)["sg_node_centroid"],
                                  good[names[0]]["sg_node_centroid"])


def test_a_cache_file_of_another_episode_version_is_rebuilt(store):
    config = GraphConfig(tau_m=0.45)
    names = EpisodeStore(store).episodes()
    folder = cache_dir(store, config)
    truth = graph_episode(store, names[1], config)
    graph_episode(store, names[0], config)
    # Episode 0's file under episode 1's name: its meta names another episode, so it is not served.
    os.replace(folder / f"{names[0]}.npz", folder / f"{names[1]}.npz")
    for key, value in graph_episode(store, names[1], config).items():
        np.testing.assert_array_equal(value, truth[key])


def test_bad_requests_say_what_to_fix(store):
    with pytest.raises(Exception, match="no episode episodes/ep_999999"):
        graph_episode(store, "ep_999999", GraphConfig())
    with pytest.raises(TypeError, match="SceneGraphConfig"):
        graph_episode(store, "ep_000000", {"max_nodes": 8})
    with pytest.raises(ValueError, match="renders camera 'wrist' at 48x48"):
        graph_episode(store, EpisodeStore(store).episodes()[0], GraphConfig(image_size=96, tau_m=0.3))
    with pytest.raises(ValueError, match="tau_m"):
        GraphConfig(tau_m=0.0)


@pytest.mark.slow
def test_workers_build_the_same_files(store):
    one, two = GraphConfig(tau_m=0.35), GraphConfig(tau_m=0.35, min_pixels=3)  # two fresh caches
    assert build_graph_cache(store, one, workers=1)["built"] == 2
    summary = build_graph_cache(store, two, workers=2)
    assert summary["built"] == 2 and summary["path"] == str(cache_dir(store, two))
    for name in EpisodeStore(store).episodes():
        a, b = graph_episode(store, name, one), graph_episode(store, name, two)
        for key in a:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)  # min_pixels 3 vs 4 changes nothing here
