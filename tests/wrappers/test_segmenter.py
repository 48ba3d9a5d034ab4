"""The learned detector (sg_bench.wrappers.perception.segmenter): it learns objects from (rgb, segmentation) pairs
and then detects them from RGB alone, through the wrapper's detector slot."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("torch")

import sg_bench  # noqa: E402,F401
from sg_bench.errors import ConfigError  # noqa: E402
from sg_bench.wrappers import SceneGraphObservation  # noqa: E402
from sg_bench.wrappers.graph_core import SceneGraphConfig  # noqa: E402
from sg_bench.wrappers.perception.frame import CameraFrame  # noqa: E402
from sg_bench.wrappers.perception.segmenter import (  # noqa: E402
    LearnedDetector,
    detection_quality,
    labels_of,
    train_segmenter,
)

NAMES = {3: "pineapple", 5: "bowl"}


def scenes(n: int, seed: int, size: int = 32):
    """Grey frames with a yellow square (instance 3) and a blue one (5) at random places, and their segmentation."""
    rng = np.random.default_rng(seed)
    rgb = np.full((n, size, size, 3), 120, np.uint8) + rng.integers(0, 20, (n, size, size, 3), dtype=np.uint8)
    seg = np.zeros((n, size, size), np.int32)
    for i in range(n):
        for iid, colour in ((3, (230, 200, 30)), (5, (30, 60, 220))):
            y, x = rng.integers(0, size - 8, 2)
            rgb[i, y:y + 8, x:x + 8] = colour
            seg[i, y:y + 8, x:x + 8] = iid
    return rgb, seg


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    path = tmp_path_factory.mktemp("segmenter") / "net.pt"
    rgb, seg = scenes(200, seed=0)
    info = train_segmenter(rgb, seg, NAMES, path, steps=250, batch_size=16, width=8)
    return path, info


def test_it_learns_the_objects_and_detects_them_from_rgb_alone(trained):
    path, info = trained
    assert info["classes"] == ["bowl", "pineapple"] and info["loss_every_100"][-1] < info["loss_every_100"][0]
    det = LearnedDetector(path)
    rgb, seg = scenes(30, seed=1)
    quality = detection_quality(det, rgb, seg, NAMES)
    for name in ("pineapple", "bowl"):
        assert quality[name]["frames_present"] == 30
        assert quality[name]["recall"] >= 0.9 and quality[name]["precision"] >= 0.9, quality
    frame = CameraFrame(rgb[0], np.ones((32, 32), np.float32), np.eye(3), np.eye(4), 10.0)  # no segmentation
    found = det.detect(frame, ["pineapple", "bowl"], {"pineapple": ["pineapple"], "bowl": ["bowl"]})
    assert sorted(d.entity for d in found) == [0, 1] and all(d.instance_id is None for d in found)
    truth = labels_of(seg[0], NAMES, det.classes)
    pine = next(d for d in found if d.entity == 0)
    assert (pine.mask & (truth == 2)).sum() / (pine.mask | (truth == 2)).sum() >= 0.5
    assert det.detect(frame, ["cup"], {"cup": ["cup"]}) == [], "objects the instruction does not name are left out"


def test_the_wrapper_takes_it_by_config_and_refuses_what_it_cannot_load(trained, tmp_path):
    path, _ = trained
    env = SceneGraphObservation(gym.make("sg_bench/PineappleBowl-v0", image_size=32), detector=f"learned:{path}")
    assert env.config.detector == f"learned:{path}" and isinstance(env.graph.detector, LearnedDetector)
    obs, _ = env.reset(seed=100_000)
    obs, *_ = env.step(np.zeros(env.action_space.shape, np.float32))
    assert obs["sg_node_mask"].shape == (8,)
    env.close()
    assert "detector" not in SceneGraphConfig().memory_graph_fields(), "the default keeps older cache keys"
    assert SceneGraphConfig(detector=f"learned:{path}").memory_graph_fields()["detector"] == f"learned:{path}"
    with pytest.raises(ConfigError, match="does not exist"):
        SceneGraphObservation(gym.make("sg_bench/PineappleBowl-v0", image_size=32),
                              detector=f"learned:{tmp_path / 'none.pt'}")
    with pytest.raises(ConfigError, match="ground_truth"):
        SceneGraphConfig(detector="yolo")
    with pytest.raises(ConfigError, match="offline cache"):
        SceneGraphConfig(detector="custom").memory_graph_fields()
