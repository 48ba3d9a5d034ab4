"""Perception noise (sg_bench.wrappers.perception.noise): each kind does what it says, at its rate, seeded."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import sg_bench  # noqa: F401
from sg_bench.errors import ConfigError
from sg_bench.wrappers import SceneGraphObservation
from sg_bench.wrappers.graph_core import SceneGraphConfig
from sg_bench.wrappers.perception.detectors import Detection
from sg_bench.wrappers.perception.frame import CameraFrame
from sg_bench.wrappers.perception.noise import NOISE_LEVELS, NoiseLevel, PerceptionNoise

H = W = 64


def frame(camera_at=(0.0, 0.0, 0.0)) -> CameraFrame:
    ext = np.eye(4)
    ext[:3, 3] = camera_at
    return CameraFrame(np.zeros((H, W, 3), np.uint8), np.ones((H, W), np.float32), np.eye(3), ext, 10.0)


def box(y0, y1, x0, x1) -> np.ndarray:
    m = np.zeros((H, W), bool)
    m[y0:y1, x0:x1] = True
    return m


def dets():
    return [Detection(box(10, 30, 10, 30), 0, 1.0, 7), Detection(box(35, 55, 35, 55), 1, 1.0, 9)]


def test_oracle_passes_the_detections_through_untouched():
    noise = PerceptionNoise("oracle")
    d = dets()
    assert noise.detections(d, frame()) is d
    assert np.array_equal(noise.centroid_offset(np.ones(3), frame()), np.zeros(3))


def test_missed_detections_come_at_their_rate():
    noise = PerceptionNoise(NoiseLevel(miss=0.3))
    noise.reset(0)
    kept = sum(len(noise.detections(dets(), frame())) for _ in range(2000))
    assert abs(1 - kept / 4000 - 0.3) < 0.03


def test_a_late_object_is_first_detected_within_its_delay():
    for seed in range(20):
        noise = PerceptionNoise(NoiseLevel(late=5))
        noise.reset(seed)
        first = next(t for t in range(20) if noise.detections(dets()[:1], frame()))
        assert 0 <= first <= 5
        assert all(noise.detections(dets()[:1], frame()) for _ in range(10)), "detected every frame after that"
    firsts = set()
    for seed in range(40):
        noise = PerceptionNoise(NoiseLevel(late=5))
        noise.reset(seed)
        firsts.add(next(t for t in range(20) if noise.detections(dets()[:1], frame())))
    assert len(firsts) >= 4, "the delay is drawn per object and episode"


def test_an_identity_swap_persists():
    noise = PerceptionNoise(NoiseLevel(swap=1.0))
    noise.reset(0)
    first = noise.detections(dets(), frame())
    assert [(d.entity, d.instance_id) for d in first] == [(0, 9), (1, 7)], "masks keep their place, ids exchange"
    calm = PerceptionNoise(NoiseLevel(swap=1e-12))
    calm.reset(0)
    calm._swap_ids(7, 9)
    again = calm.detections(dets(), frame())
    assert [d.instance_id for d in again] == [9, 7], "a swapped pair stays swapped"


def test_partial_masks_lose_a_band_and_jitter_shifts_the_mask():
    noise = PerceptionNoise(NoiseLevel(partial=1.0))
    noise.reset(0)
    original = dets()[0].mask
    for _ in range(50):
        m = noise.detections(dets()[:1], frame())
        if m:
            assert (m[0].mask <= original).all() and m[0].mask.sum() >= original.sum() // 2 - 20
    shifted = PerceptionNoise(NoiseLevel(jitter=0.2))
    shifted.reset(0)
    moved = 0
    for _ in range(50):
        m = shifted.detections(dets()[:1], frame())[0].mask
        assert m.sum() == original.sum(), "a shift inside the frame keeps the area"
        moved += not np.array_equal(m, original)
    assert moved > 30


def test_centroid_noise_grows_with_depth():
    noise = PerceptionNoise(NoiseLevel(centroid_m=0.01, centroid_rel=0.02))
    noise.reset(0)
    for z in (1.0, 4.0):
        offsets = np.stack([noise.centroid_offset(np.array([0.0, 0.0, z]), frame()) for _ in range(4000)])
        assert abs(offsets.std() / (0.01 + 0.02 * z) - 1) < 0.05, z
    near = noise.centroid_offset(np.array([1.0, 0.0, 0.0]), frame(camera_at=(1.0, 0.0, 0.0)))
    assert np.abs(near).max() < 0.06, "depth is the distance from the camera"


def test_the_same_episode_seed_draws_the_same_noise_and_another_does_not():
    env = SceneGraphObservation(gym.make("sg_bench/PineappleBowl-v0", image_size=48), noise="harsh")

    def run(seed):
        obs, _ = env.reset(seed=seed)
        out = [obs["sg_node_centroid"].copy()]
        for _ in range(15):
            obs, *_ = env.step(np.zeros(env.action_space.shape, np.float32))
            out.append(obs["sg_node_centroid"].copy())
        return np.stack(out)

    a, b, c = run(5), run(5), run(6)
    env.close()
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_the_ladder_rises_and_bad_levels_are_refused():
    names = list(NOISE_LEVELS)
    assert names == ["oracle", "mild", "realistic", "harsh"]
    for lo, hi in zip(names[:-1], names[1:], strict=True):
        a, b = NOISE_LEVELS[lo], NOISE_LEVELS[hi]
        assert all(getattr(a, f) <= getattr(b, f) for f in ("miss", "late", "swap", "partial", "jitter",
                                                             "centroid_m", "centroid_rel")) and a != b
    with pytest.raises(ConfigError, match="use one of"):
        SceneGraphConfig(noise="loud")
    with pytest.raises(ConfigError, match="noise_seed"):
        SceneGraphConfig(noise="mild", noise_seed=-1)
    with pytest.raises(ConfigError, match="probability"):
        NoiseLevel(miss=1.5)


def test_one_kind_of_a_levels_errors_keeps_its_rate_and_turns_the_others_off():
    from sg_bench.wrappers.perception.noise import NOISE_KINDS, noise_level

    real = NOISE_LEVELS["realistic"]
    assert noise_level("realistic:miss") == NoiseLevel(miss=real.miss)
    assert noise_level("harsh:swap+centroid") == NoiseLevel(swap=NOISE_LEVELS["harsh"].swap,
                                                            centroid_m=NOISE_LEVELS["harsh"].centroid_m,
                                                            centroid_rel=NOISE_LEVELS["harsh"].centroid_rel)
    # every kind of a level together is the level
    assert noise_level("realistic:" + "+".join(NOISE_KINDS)) == real
    # a kind alone draws its own errors: here only drops, never a moved mask
    noise = PerceptionNoise("realistic:miss")
    noise.reset(0)
    kept = [d for _ in range(200) for d in noise.detections(dets(), frame())]
    assert 0 < 400 - len(kept) < 120 and all(d.mask.sum() == 400 for d in kept)
    assert SceneGraphConfig(noise="mild:late").noise == "mild:late"
    for bad, match in (("realistic:blur", r"kinds of error joined by '\+'"), ("realistic:miss+miss", "distinct"),
                       ("loud:miss", "LEVEL:KIND"), ("realistic:", "distinct kinds")):
        with pytest.raises(ConfigError, match=match):
            SceneGraphConfig(noise=bad)
