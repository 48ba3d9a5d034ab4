"""SceneGraphObservation: memory semantics, modes, tau_m, identities, accuracy, third-party envs, bad configs."""

from __future__ import annotations

import http.server
import json
import threading

import gymnasium as gym
import numpy as np
import pytest

import sg_bench  # noqa: F401
from sg_bench.envs.experts import make_expert
from sg_bench.envs.rollout import run_episode
from sg_bench.wrappers import SceneGraphObservation, to_graph_instance
from sg_bench.wrappers.adapters import name_words
from sg_bench.wrappers.perception.detectors import Detection, GroundTruthDetector
from sg_bench.wrappers.perception.entities import LLMExtractor, VocabularyExtractor, parse_entity_list, resolve_entities
from sg_bench.wrappers.perception.fusion import (
    MAX_POINTS,
    TRACK_SHARE,
    FrameView,
    FusedCentres,
    beside,
    interior_points,
    register,
    spread,
)
from sg_bench.wrappers.perception.geometry import (
    backproject,
    crop_resize,
    crop_squares,
    erode,
    mask_window,
    mean_point,
    resize,
)
from tests.fake_camera_env import FakeCameraEnv


def node_of(env, name):
    return next(i for i, n in enumerate(env.nodes) if env.adapter.instance_names[n.instance_id] == name)


# ------------------------------------------------------------------ fake env (no MuJoCo)
def test_entities_come_from_the_instruction():
    env = SceneGraphObservation(FakeCameraEnv())
    obs, info = env.reset(seed=0)
    assert env.entities == ["cube", "plate"], "the lamp is not in the instruction"
    assert info["sg_num_nodes"] == 1, "only the cube is in the first view"
    assert env.observation_space.contains(obs)


def test_mean_point_is_the_mean_of_the_back_projected_points():
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.3, 2.0, (20, 30)).astype(np.float32)
    mask = rng.random((20, 30)) < 0.3
    k = np.array([[40.0, 0, 15.5], [0, 42.0, 9.0], [0, 0, 1]], np.float32)
    t = np.eye(4)
    t[:3, :3] = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    t[:3, 3] = (0.4, -1.0, 0.7)
    rows, cols = np.nonzero(mask)
    expected = backproject(depth, mask, k, t, offset=(5, 7)).mean(axis=0)
    got = mean_point(rows + 5, cols + 7, depth[rows, cols], k, t)
    assert np.allclose(got, expected, atol=1e-9)
    assert not np.allclose(got, backproject(depth, mask, k, t).mean(axis=0), atol=1e-3)  # the offset counts


def test_memory_keeps_centroid_and_zeroes_box_out_of_view():
    env = SceneGraphObservation(FakeCameraEnv())
    obs, _ = env.reset(seed=0)
    cube = node_of(env, "cube")
    seen = obs["sg_node_centroid"][cube].copy()
    np.testing.assert_allclose(seen[:2], [0.0, 0.0], atol=0.02)
    assert obs["sg_node_bbox"][cube].any() and obs["sg_node_visible"][cube] == 1
    obs, *_ = env.step(np.array([0.35]))
    obs, *_ = env.step(np.array([0.35]))  # the view is now x in [0.2, 1.2]: cube out, plate in
    assert obs["sg_node_visible"][cube] == 0 and obs["sg_node_mask"][cube] == 1
    assert not obs["sg_node_bbox"][cube].any()
    np.testing.assert_array_equal(obs["sg_node_centroid"][cube], env.nodes[cube].centroid)
    assert obs["sg_node_last_seen"][cube] < 2
    plate = node_of(env, "plate")  # the plate came into view meanwhile
    assert obs["sg_node_visible"][plate] == 1
    obs, *_ = env.step(np.array([-0.7]))  # back: the cube reappears and is updated
    assert obs["sg_node_visible"][cube] == 1 and obs["sg_node_last_seen"][cube] == 3
    assert obs["sg_node_bbox"][cube].any()


def test_out_of_view_centroid_is_kept_exactly():
    env = SceneGraphObservation(FakeCameraEnv())
    obs, _ = env.reset(seed=0)
    cube = node_of(env, "cube")
    before = obs["sg_node_centroid"][cube].copy()
    obs, *_ = env.step(np.array([0.7]))  # the view is now x in [0.2, 1.2]: the cube is out of it
    env.unwrapped.objects["cube"] = (-0.2, 0.1, 0.05, 0.1)  # moved while unseen: memory cannot know
    for _ in range(5):
        obs, *_ = env.step(np.array([0.0]))
    assert obs["sg_node_visible"][cube] == 0
    np.testing.assert_array_equal(obs["sg_node_centroid"][cube], before)


def test_edge_hold_keeps_the_centroid_of_a_whole_view_through_a_small_view_cut_by_the_frame():
    def centroids(edge_hold, start=None, moves=(-0.48, 0.48)):
        fake = FakeCameraEnv(start)
        env = SceneGraphObservation(fake, edge_hold=edge_hold)
        obs, _ = env.reset(seed=0)
        out = [obs["sg_node_centroid"][node_of(env, "cube")].copy()]
        for dx in moves:  # the view x in [-0.98, 0.02]: the cube (x in +-0.05) cut by the right edge; back
            obs, *_ = env.step(np.array([dx]))
            cube = node_of(env, "cube")
            assert obs["sg_node_visible"][cube] == 1
            out.append(obs["sg_node_centroid"][cube].copy())
        return out

    whole, cut, back = centroids(0.0)  # the default: every view moves the centroid, the cut one off the centre
    assert abs(whole[0]) < 0.005 and cut[0] < -0.01 and abs(back[0]) < 0.005
    whole, cut, back = centroids(0.05)  # a 24-pixel sliver, under 5 % of the frame: the whole view's is kept
    np.testing.assert_array_equal(cut, whole)
    np.testing.assert_array_equal(back, whole)
    assert centroids(0.005)[1][0] < -0.01  # the sliver covers more than 0.5 % of the frame: it updates
    # a cube first seen cut (x in [0.43, 0.53] against the view's 0.5) takes the cut centroid, then the whole one
    first, then = centroids(0.05, {"cube": (0.48, 0.0, 0.05, 0.1), "plate": (0.8, 0.2, 0.1, 0.02)}, (0.48,))
    assert 0.43 < first[0] < 0.47 and abs(first[1]) < 0.005 and abs(then[0] - 0.48) < 0.005
    env = SceneGraphObservation(FakeCameraEnv(), edge_hold=0.05)  # a cut view far from the old centroid: moved
    env.reset(seed=0)
    env.unwrapped.objects["cube"] = (0.0, 0.47, 0.05, 0.1)  # cut by the top edge, 0.47 m from where it was seen
    obs, *_ = env.step(np.array([0.0]))
    assert 0.42 < obs["sg_node_centroid"][node_of(env, "cube")][1] < 0.47
    with pytest.raises(ValueError, match=r"edge_hold=1.0 is a share of the frame's pixels: use one in \[0, 1\)"):
        SceneGraphObservation(FakeCameraEnv(), edge_hold=1.0)
    fields = SceneGraphObservation(FakeCameraEnv()).config.memory_graph_fields()
    assert "edge_hold" not in fields  # the caches built before the option keep their keys
    assert SceneGraphObservation(FakeCameraEnv(), edge_hold=0.05).config.memory_graph_fields()["edge_hold"] == 0.05


def test_visible_objects_mode_forgets_what_is_out_of_view():
    env = SceneGraphObservation(FakeCameraEnv(), memory=False)
    obs, _ = env.reset(seed=0)
    cube = node_of(env, "cube")
    env.step(np.array([0.35]))
    obs, *_ = env.step(np.array([0.35]))
    assert obs["sg_node_mask"][cube] == 0 and not obs["sg_node_centroid"][cube].any()
    assert obs["sg_node_entity"][cube] == -1


@pytest.mark.parametrize("drop", [("centroid",), ("centroid", "bbox")])
def test_ablation_modes_zero_the_dropped_attributes(drop):
    env = SceneGraphObservation(FakeCameraEnv(), drop=drop)
    obs, _ = env.reset(seed=0)
    assert not obs["sg_node_centroid"].any()
    assert obs["sg_node_bbox"].any() == ("bbox" not in drop)
    assert obs["sg_node_mask"].sum() == 1 and obs["sg_node_crop"].any()


class DuplicatingDetector:
    """Reports each object twice (the second mask shifted by a few pixels) and without instance ids."""

    def __init__(self, shift):
        self.gt, self.shift = GroundTruthDetector(), shift

    def detect(self, frame, entities, entity_objects):
        out = []
        for d in self.gt.detect(frame, entities, entity_objects):
            out.append(Detection(d.mask, d.entity))
            out.append(Detection(np.roll(d.mask, self.shift, axis=1), d.entity))
        return out


@pytest.mark.parametrize("tau_m, expected_nodes", [(0.5, 1), (0.95, 2)])
def test_tau_m_decides_when_a_detection_is_a_new_node(tau_m, expected_nodes):
    # The cube's mask is 7 px wide: shifted by 2 px, the duplicate overlaps it by 5/7 = 0.71.
    env = SceneGraphObservation(FakeCameraEnv(), detector=DuplicatingDetector(2), tau_m=tau_m)
    _, info = env.reset(seed=0)
    assert info["sg_num_nodes"] == expected_nodes


def test_max_nodes_counts_dropped_detections():
    objects = {f"cube{k}": (-0.4 + 0.1 * k, 0.0, 0.03, 0.1) for k in range(8)}
    fake = FakeCameraEnv(objects)
    fake.vocabulary = {n: ("cube",) for n in objects}
    fake.instruction = "stack the cubes"
    env = SceneGraphObservation(fake, max_nodes=5)
    obs, info = env.reset(seed=0)
    assert info["sg_num_nodes"] == 5 and info["sg_dropped"] == 3 and obs["sg_node_mask"].sum() == 5


def test_graph_instance_is_a_two_level_tree():
    env = SceneGraphObservation(FakeCameraEnv())
    env.reset(seed=0)
    obs, *_ = env.step(np.array([0.3]))
    g = to_graph_instance(obs)
    n = int(obs["sg_node_mask"].sum())
    assert g.nodes.shape == (n + 1, 8)
    np.testing.assert_array_equal(g.nodes[0, :4], [0, 1, 0, 1])
    np.testing.assert_array_equal(g.edge_links[:, 0], 0)
    assert sorted(g.edge_links[:, 1]) == list(range(1, n + 1))


# ------------------------------------------------------------------------ real tasks
def rollout(env, seed=0, steps=400):
    """The observations of the expert's first `steps` steps (and the reset's)."""
    return [obs for obs, _ in rollout_nodes(env, seed, steps)]


def rollout_nodes(env, seed=0, steps=400):
    """(observation, node states) of the expert's first `steps` steps (and the reset's): each node's (instance id,
    entity, mask) when the observation was made (the nodes change as the episode goes on)."""
    seen = []

    def keep(obs):
        seen.append((obs, [(n.instance_id, n.entity, n.mask) for n in env.nodes]))

    run_episode(env, make_expert(env), seed, on_reset=lambda obs, info: keep(obs),
                on_step=lambda step: keep(step.next_obs), max_steps=steps)
    return seen


def test_real_task_identities_never_swap_and_centroids_are_accurate():
    env = SceneGraphObservation(gym.make("sg_bench/CleanTable-v0", num_toys=3))
    base = env.unwrapped
    errors = {}

    def check(obs):
        seg = obs["wrist_segmentation"]
        centers = base.object_centers()
        for i in np.flatnonzero(obs["sg_node_visible"]):
            node = env.nodes[i]
            name = base.object_names[node.instance_id]
            assert name in env.entity_objects[env.entities[node.entity]], "node entity matches its object"
            assert np.all(seg[node.mask] == node.instance_id), "the node's mask is its own object's"
            error = np.linalg.norm(obs["sg_node_centroid"][i] - centers[node.instance_id - 1])
            errors.setdefault(name, []).append(error)

    run_episode(env, make_expert(env), 0, on_reset=lambda obs, info: check(obs),
                on_step=lambda step: check(step.next_obs), max_steps=400)
    assert {"pineapple", "apple", "banana", "cabinet_drawer"} <= set(errors)
    for toy in ("pineapple", "apple", "banana"):
        assert np.median(errors[toy]) < 0.025, f"{toy}: median centroid error {np.median(errors[toy]):.3f} m"


class NoIdDetector(GroundTruthDetector):
    def detect(self, frame, entities, entity_objects):
        return [Detection(d.mask, d.entity) for d in super().detect(frame, entities, entity_objects)]


def test_reprojection_tracker_keeps_identities_without_instance_ids():
    env = SceneGraphObservation(gym.make("sg_bench/FeedAnimals-v0"), detector=NoIdDetector())
    truth: dict[int, set] = {}
    for obs, nodes in rollout_nodes(env, seed=1):
        seg = obs["wrist_segmentation"]
        for i in np.flatnonzero(obs["sg_node_visible"]):
            ids, counts = np.unique(seg[nodes[i][2]], return_counts=True)
            truth.setdefault(i, set()).add(int(ids[np.argmax(counts)]))
    assert truth and all(len(v) == 1 for v in truth.values()), f"node -> objects seen: {truth}"
    assert len({next(iter(v)) for v in truth.values()}) == len(truth), "two nodes never share an object"


def test_feed_animals_graph_remembers_the_animal():
    env = SceneGraphObservation(gym.make("sg_bench/FeedAnimals-v0", animal="chicken"))
    frames = list(rollout(env, seed=2))
    chicken = node_of(env, "chicken")
    visible = [int(o["sg_node_visible"][chicken]) for o in frames]
    assert visible[0] == 1 and 0 in visible, "seen at the start, then out of view"
    later = [o for o, v in zip(frames, visible, strict=True) if not v]
    assert all(o["sg_node_mask"][chicken] == 1 for o in later)


def test_third_party_gymnasium_mujoco_env():
    env = SceneGraphObservation(gym.make("Pusher-v5"), instruction="push the object to the goal",
                                camera="free:90,-60,2.5", image_size=96)
    obs, info = env.reset(seed=0)
    assert env.entities == ["object", "goal"] and info["sg_num_nodes"] == 2
    data = env.unwrapped.data
    for i, node in enumerate(env.nodes):
        assert np.linalg.norm(obs["sg_node_centroid"][i] - data.xpos[node.instance_id]) < 0.04
    assert obs["observation"].shape == env.unwrapped.observation_space.shape
    obs, *_ = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs)
    env.close()


# -------------------------------------------------------------------- bad configurations
def test_bad_configurations_fail_at_construction_with_the_fix():
    with pytest.raises(ValueError, match="obs_mode='rgbd'"):
        SceneGraphObservation(gym.make("sg_bench/PineappleBowl-v0", obs_mode="state"))
    with pytest.raises(ValueError, match="only .*centroid.*bbox"):
        SceneGraphObservation(FakeCameraEnv(), drop=("embedding",))
    with pytest.raises(ValueError, match="tau_m"):
        SceneGraphObservation(FakeCameraEnv(), tau_m=0.0)
    with pytest.raises(ValueError, match="name the camera"):
        SceneGraphObservation(gym.make("Pusher-v5"), instruction="push")
    with pytest.raises(ValueError, match=r"cameras: \[\]"):
        SceneGraphObservation(gym.make("Pusher-v5"), instruction="push", camera="head")
    with pytest.raises(ValueError, match="instruction"):
        SceneGraphObservation(gym.make("Pusher-v5"), camera="free")
    with pytest.raises(ValueError, match="no MuJoCo model"):
        SceneGraphObservation(gym.make("CartPole-v1"), instruction="balance the pole", camera="free")


# ---------------------------------------------------------------------------- entities
def test_vocabulary_extractor_handles_plurals_and_phrases():
    vocab = {"apple": ("apple", "fruit"), "bowl": ("bowl",), "cabinet_drawer": ("drawer",), "lamp": ()}
    assert VocabularyExtractor().extract("Put the apples in the bowls, then close the drawer.", vocab) == [
        "apple", "bowl", "cabinet_drawer"]
    assert VocabularyExtractor().extract("Clean the cabinet drawer", vocab) == ["cabinet_drawer"]


class FakeLLM(http.server.BaseHTTPRequestHandler):
    requests = []

    def do_POST(self):
        body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
        FakeLLM.requests.append(body)
        content = 'The task-relevant objects are: ["microwave", "cup"]'
        data = json.dumps({"choices": [{"message": {"role": "assistant", "content": content}}]}).encode()
        self.send_response(200)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def log_message(self, *args):
        pass


def test_llm_extractor_against_a_local_fake_server_and_its_cache(tmp_path):
    server = http.server.HTTPServer(("127.0.0.1", 0), FakeLLM)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        url = f"http://127.0.0.1:{server.server_port}/v1"
        llm = LLMExtractor(url, model="gpt-test", cache_dir=tmp_path)
        assert llm.extract("Heat up a cup of tea") == ["microwave", "cup"]
        assert "Imagine you are a robot performing the task \"Heat up a cup of tea\"" in \
            FakeLLM.requests[-1]["messages"][0]["content"]
        assert FakeLLM.requests[-1]["model"] == "gpt-test"
        n = len(FakeLLM.requests)
        again = LLMExtractor(url, model="gpt-test", cache_dir=tmp_path).extract("Heat up a cup of tea")
        assert again == ["microwave", "cup"]
        assert len(FakeLLM.requests) == n, "a cached answer does not call the server"
    finally:
        server.shutdown()
    with pytest.raises(ConnectionError, match="did not answer"):
        LLMExtractor(url, model="gpt-test", cache_dir=tmp_path / "empty", timeout=2).extract("Throw the trash")


def test_parse_entity_list_reads_lists_in_several_forms():
    assert parse_entity_list('["Cup", "microwave"]') == ["cup", "microwave"]
    assert parse_entity_list("1. trash can\n2. box\n") == ["trash can", "box"]
    assert parse_entity_list("- cup\n- microwave") == ["cup", "microwave"]


def test_dinov2_encoder_with_a_tiny_random_model():
    encoder = tiny_dinov2()
    env = SceneGraphObservation(FakeCameraEnv(), encoder=encoder)
    obs, _ = env.reset(seed=0)
    assert obs["sg_node_embedding"].shape == (8, 32) and obs["sg_root_embedding"].shape == (32,)
    assert "sg_node_crop" not in obs and env.observation_space.contains(obs)
    cube = node_of(env, "cube")
    assert np.abs(obs["sg_node_embedding"][cube]).sum() > 0
    # Masked pooling: different regions give different embeddings; the root is the CLS token.
    rgb = (np.random.default_rng(0).random((64, 64, 3)) * 255).astype(np.uint8)
    a, b = np.zeros((64, 64), bool), np.zeros((64, 64), bool)
    a[:20, :20], b[40:, 40:] = True, True
    ea, eb = encoder.encode(rgb, [None, None], [a, b])
    assert not np.allclose(ea, eb)
    # The root is the CLS token of the same forward pass (16 patches of 14 px at 56 px).
    cls, patches = encoder._features(rgb)
    np.testing.assert_array_equal(encoder.encode_image(rgb), cls)
    assert patches.shape == (4, 4, 32)
    np.testing.assert_allclose(ea, patches[0, 0], rtol=1e-5)  # the 20x20 corner mask holds patch (0, 0)


def tiny_dinov2():
    torch = pytest.importorskip("torch")
    transformers = pytest.importorskip("transformers")
    from sg_bench.wrappers.perception.encoders import DinoV2Encoder

    cfg = transformers.Dinov2Config(hidden_size=32, num_hidden_layers=2, num_attention_heads=2, intermediate_size=64,
                                    patch_size=14, image_size=56)
    torch.manual_seed(0)
    return DinoV2Encoder(transformers.Dinov2Model(cfg), image_size=56)


def test_dinov2_features_follow_the_frame_content_not_its_address():
    encoder = tiny_dinov2()
    rng = np.random.default_rng(1)
    a, b = (rng.random((64, 64, 3)) * 255).astype(np.uint8), (rng.random((64, 64, 3)) * 255).astype(np.uint8)
    buffer = np.empty_like(a)  # an env that renders every frame into one buffer
    buffer[...] = a
    root_a = encoder.encode_image(buffer).copy()
    buffer[...] = b
    root_b = encoder.encode_image(buffer)
    assert not np.allclose(root_a, root_b), "a new frame in the same buffer got the old frame's embedding"
    np.testing.assert_array_equal(root_b, tiny_dinov2().encode_image(b))
    # Consecutive frames of a moving camera, and the first frame after a reset, get their own root embedding.
    env = SceneGraphObservation(FakeCameraEnv(), encoder=encoder)
    roots = [env.reset(seed=0)[0]["sg_root_embedding"]]
    roots += [env.step(np.array([0.3]))[0]["sg_root_embedding"] for _ in range(2)]
    roots.append(env.reset(seed=0)[0]["sg_root_embedding"])
    assert not np.allclose(roots[0], roots[1]) and not np.allclose(roots[1], roots[2])
    np.testing.assert_allclose(roots[3], roots[0], rtol=1e-6)


def test_entity_index_space_is_bounded_by_the_entities_not_the_slots():
    # Only the plate (entity 1 of ['cube', 'plate']) is in view: with one slot its index exceeds max_nodes - 1.
    fake = FakeCameraEnv({"cube": (0.8, 0.0, 0.05, 0.1), "plate": (0.0, 0.0, 0.1, 0.02)})
    env = SceneGraphObservation(fake, max_nodes=1)
    obs, _ = env.reset(seed=0)
    assert env.entities == ["cube", "plate"] and obs["sg_node_entity"][0] == 1
    assert env.observation_space["sg_node_entity"].high.tolist() == [1]
    assert env.observation_space.contains(obs)


def test_image_size_that_an_sg_bench_env_does_not_render_is_refused():
    with pytest.raises(ValueError, match=r"renders camera 'cam' at 64x64.*gym.make"):
        SceneGraphObservation(FakeCameraEnv(), image_size=96)
    with pytest.raises(ValueError, match=r"renders camera 'wrist' at 48x48"):
        SceneGraphObservation(gym.make("sg_bench/PineappleBowl-v0", image_size=48), image_size=96)
    SceneGraphObservation(FakeCameraEnv(), image_size=64)  # the size it renders is accepted


def test_distinct_bodies_named_distinctly_get_distinct_entities():
    vocab = {n: name_words(n) for n in ("ball", "target_ball", "aux_1", "aux_2")}
    assert name_words("aux_1") == ("aux 1", "aux") and name_words("target_ball2") == ("target ball 2", "target", "ball")
    assert resolve_entities(["ball", "target_ball"], vocab) == {"ball": ["ball"], "target_ball": ["target_ball"]}
    assert resolve_entities(["ball", "target"], vocab) == {"ball": ["ball"], "target": ["target_ball"]}
    assert resolve_entities(["aux_1", "aux_2"], vocab) == {"aux_1": ["aux_1"], "aux_2": ["aux_2"]}
    assert resolve_entities(["aux"], vocab) == {"aux": ["aux_1", "aux_2"]}, "one word for both: one entity"
    # Ant-v5: each aux body is its own entity, so their nodes never share an entity index.
    env = SceneGraphObservation(gym.make("Ant-v5"), instruction="walk with the aux legs", camera="free", image_size=64)
    env.reset(seed=0)
    names = {env.adapter.instance_names[n.instance_id]: n.entity for n in env.nodes}
    aux = [names[k] for k in ("aux_1", "aux_2", "aux_3", "aux_4") if k in names]
    assert len(aux) >= 2 and len(set(aux)) == len(aux), names
    env.close()


def test_free_camera_fits_the_scene_and_an_unseen_entity_warns():
    # MuJoCo's default free view showed the fingertip and target at 2 px; the fitted one keeps both in view
    # (about 11 px each at 128 px) while the arm swings.
    env = SceneGraphObservation(gym.make("Reacher-v5"), instruction="touch the target with the fingertip",
                                camera="free", image_size=128)
    env.action_space.seed(0)
    obs, info = env.reset(seed=0)
    assert env.entities == ["fingertip", "target"] and info["sg_num_nodes"] == 2
    data = env.unwrapped.data
    seen = np.zeros(2)
    for _ in range(20):
        for i in np.flatnonzero(obs["sg_node_visible"]):
            node = env.nodes[i]
            assert np.linalg.norm(obs["sg_node_centroid"][i] - data.xpos[node.instance_id]) < 0.02
            seen[i] += 1
        obs, *_ = env.step(env.action_space.sample())
    assert seen.min() >= 18, f"steps each node was seen, of 20: {seen}"
    env.close()
    far = SceneGraphObservation(gym.make("Reacher-v5"), instruction="touch the target with the fingertip",
                                camera="free:90,-45,4", image_size=64, warn_after=5)
    with pytest.warns(RuntimeWarning, match=r"\['fingertip', 'target'\].*not detected in the first 5 steps"):
        _, info = far.reset(seed=0)
        for _ in range(5):
            *_, info = far.step(far.action_space.sample())
    assert info["sg_num_nodes"] == 0
    far.close()
    with pytest.raises(ValueError, match="free:azimuth,elevation,distance"):
        SceneGraphObservation(gym.make("Reacher-v5"), instruction="reach", camera="free:90,-45")


def test_occluder_depth_on_a_small_mask_edge_is_rejected():
    # A small diamond (6 px in view) whose mask's bottom row (4 px) holds the depth of an arm in front of it.
    fake = FakeCameraEnv({"cube": (0.0, 0.0, 0.05, 0.1, "diamond"), "plate": (0.8, 0.2, 0.1, 0.02)},
                         occluder=(0.0, -0.22, 0.5, 0.25, 0.4, 1))
    env = SceneGraphObservation(fake)
    obs, _ = env.reset(seed=0)
    cube = node_of(env, "cube")
    mask = env.nodes[cube].mask
    depth = obs["cam_depth"][mask]
    assert mask.sum() == 6 and np.isclose(depth, 0.6).sum() == 4, "the setup: most of the mask is the arm's depth"
    x, y, z = obs["sg_node_centroid"][cube]
    assert 0.05 < z < 0.11 and 0.0 < y < 0.05, f"centroid {x, y, z}: the cube's top is at z=0.1, the arm at 0.4"


def test_pusher_object_centroid_is_not_pulled_onto_the_arm():
    import mujoco

    base = gym.make("Pusher-v5")
    cam = mujoco.MjvCamera()
    mujoco.mjv_defaultFreeCamera(base.unwrapped.model, cam)  # the view of the first report (0.40 m off)
    env = SceneGraphObservation(base, instruction="push the object to the goal", image_size=96,
                                camera=f"free:{cam.azimuth},{cam.elevation},{cam.distance}")
    obs, _ = env.reset(seed=0)
    data = env.unwrapped.data
    errors = []
    for _ in range(20):
        for i, node in enumerate(env.nodes):
            if obs["sg_node_visible"][i] and env.adapter.instance_names[node.instance_id] == "object":
                errors.append(np.linalg.norm(obs["sg_node_centroid"][i] - data.xpos[node.instance_id]))
        obs, *_ = env.step(np.zeros(env.action_space.shape, np.float32))
    assert len(errors) == 20 and max(errors) < 0.07, f"object centroid errors {np.round(errors, 3)}"
    env.close()


# ------------------------------------------------------------------------ fused centres
def test_fused_centre_of_a_partly_seen_object_converges_and_holds_through_cut_views():
    def plate_centroids(centroid):
        env = SceneGraphObservation(FakeCameraEnv(), centroid=centroid)
        env.reset(seed=0)
        out = []
        for dx in (0.3, 0.2, -0.2, -0.6, 0.6):  # the view's right edge at x 0.8 (cut), 1.0 (whole), 0.8, 0.2, 0.8
            obs, *_ = env.step(np.array([dx]))
            out.append(obs["sg_node_centroid"][node_of(env, "plate")].copy())
        return out

    # The plate (x in [0.7, 0.9], top at z 0.02) first cut by the frame's right edge, then whole, then cut again.
    cut, whole, cut_again, away, back = plate_centroids("fused")
    assert 0.72 < cut[0] < 0.77, "the centre of the part seen so far"
    assert abs(whole[0] - 0.8) < 0.005 and abs(whole[1] - 0.2) < 0.012 and abs(whole[2] - 0.02) < 1e-4
    for later in (cut_again, away, back):  # a cut view adds no points outside the box; out of view nothing moves
        np.testing.assert_array_equal(later, whole)
    frame_cut, frame_whole, frame_cut_again, *_ = plate_centroids("frame")
    assert frame_cut_again[0] < 0.77 and frame_cut_again[2] < 0.0, "the frame centroid: the cut part, pushed below"


def test_fused_centre_is_kept_exactly_out_of_view_and_starts_again_when_the_object_moves():
    env = SceneGraphObservation(FakeCameraEnv(), centroid="fused")
    obs, _ = env.reset(seed=0)
    cube = node_of(env, "cube")
    before = obs["sg_node_centroid"][cube].copy()
    obs, *_ = env.step(np.array([0.7]))  # out of view
    env.unwrapped.objects["cube"] = (-0.2, 0.1, 0.05, 0.1)  # moved while unseen: memory cannot know
    for _ in range(5):
        obs, *_ = env.step(np.array([0.0]))
    assert obs["sg_node_visible"][cube] == 0
    np.testing.assert_array_equal(obs["sg_node_centroid"][cube], before)
    obs, *_ = env.step(np.array([-0.7]))  # back in view, somewhere else: the old points are dropped
    assert obs["sg_node_visible"][cube] == 1 and env.graph.fused.restarts[cube] == 1
    np.testing.assert_allclose(obs["sg_node_centroid"][cube][:2], [-0.2, 0.1], atol=0.025)
    env.unwrapped.objects["cube"] = (0.0, -0.15, 0.05, 0.1)  # moved in view by 25 cm
    obs, *_ = env.step(np.array([0.0]))
    assert env.graph.fused.restarts[cube] == 2
    np.testing.assert_allclose(obs["sg_node_centroid"][cube][:2], [0.0, -0.15], atol=0.025)
    for _ in range(3):  # a static view again and again: no restart, the same centre
        again, *_ = env.step(np.array([0.0]))
    assert env.graph.fused.restarts[cube] == 2
    np.testing.assert_array_equal(again["sg_node_centroid"][cube], obs["sg_node_centroid"][cube])


def test_fused_centre_converges_on_a_fixture_of_a_real_task():
    # PineappleBowl, seed 0: the bowl (17 cm across) is cut by the frame's edge for the first 90 steps, then seen
    # whole as the arm carries the pineapple over it (measured: 5.5 cm off while cut, 0.5 cm at the end; the frame
    # centroid 5.1 cm at the median).
    env = SceneGraphObservation(gym.make("sg_bench/PineappleBowl-v0", image_size=64), centroid="fused")
    base = env.unwrapped
    errors, voxels = [], []

    def look(obs):
        for i in np.flatnonzero(obs["sg_node_visible"]):
            node = env.nodes[i]
            if base.object_names[node.instance_id] == "bowl":
                truth = base.object_centers()[node.instance_id - 1]
                errors.append(float(np.linalg.norm(obs["sg_node_centroid"][i] - truth)))
                voxels.append(env.graph.fused.voxel_count(i))

    run_episode(env, make_expert(env), 0, on_reset=lambda obs, info: look(obs),
                on_step=lambda step: look(step.next_obs))
    assert len(errors) > 40 and errors[0] > 0.04, f"the first views show part of the bowl: {errors[0]:.3f} m"
    assert errors[-1] < 0.015, f"seen whole, the bowl's centre is found: {errors[-1]:.3f} m"
    assert np.all(np.diff(errors) < 0.005), "more views never move it much further off"
    assert voxels[-1] > 3 * voxels[0] and env.graph.fused.restarts[node_of(env, "bowl")] == 0
    env.close()


def test_fused_centre_keeps_a_flat_disc_on_its_surface():
    # Pusher-v5's goal is a disc 2 mm thick; the frame centroid pushes it 3 cm behind along the viewing ray.
    along = {}
    for centroid in ("frame", "fused"):
        env = SceneGraphObservation(gym.make("Pusher-v5"), instruction="push the object to the goal", camera="free",
                                    image_size=128, centroid=centroid)
        obs, _ = env.reset(seed=0)
        goal = next(i for i, n in enumerate(env.nodes) if env.adapter.instance_names[n.instance_id] == "goal")
        truth = env.unwrapped.data.xpos[env.nodes[goal].instance_id].copy()
        ray = truth - env.adapter.read(env.env, obs).extrinsics[:3, 3]
        along[centroid] = float((obs["sg_node_centroid"][goal] - truth) @ ray / np.linalg.norm(ray))
        if centroid == "fused":
            assert np.linalg.norm(obs["sg_node_centroid"][goal] - truth) < 0.015
        env.close()
    assert along["frame"] > 0.02, f"the setup: the frame centroid lies {along['frame']:.3f} m behind the disc"
    assert abs(along["fused"]) < 0.015, f"fused: {along['fused']:.3f} m along the ray"


def test_register_recovers_a_rigid_motion_and_refuses_another_shape():
    # An L of two panels (a door and its edge, 1.5 cm voxels), seen again turned 4 degrees about a vertical axis at
    # its far end and partly: the view shows 60 % of it, plus a part never seen before (off the model).
    g = np.stack(np.meshgrid(np.arange(0, 0.45, 0.015), np.arange(0, 0.3, 0.015)), -1).reshape(-1, 2)
    model = np.r_[np.c_[g[:, 0], np.zeros(len(g)), g[:, 1]], np.c_[np.zeros(len(g)), g[:, 0] / 3, g[:, 1]]]
    a = np.deg2rad(4.0)
    rot = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    hinge = np.array([0.45, 0.0, 0.0])
    rng = np.random.default_rng(0)
    seen = model[rng.random(len(model)) < 0.6]
    new = np.c_[rng.uniform(0.0, 0.45, 40), np.full(40, -0.1), rng.uniform(0.3, 0.4, 40)]  # unseen before
    view = np.r_[(seen - hinge) @ rot.T + hinge, new] + rng.normal(0.0, 0.001, (len(seen) + 40, 3))
    r, t, share = register(model, view, 0.0175)
    moved = model @ r.T + t
    truth = (model - hinge) @ rot.T + hinge
    assert np.abs(moved - truth).max() < 0.01, f"{np.abs(moved - truth).max():.4f} m off the true motion"
    assert share > TRACK_SHARE
    ball = rng.normal(size=(300, 3))  # another shape where the model was: a ball 30 cm across
    ball = model.mean(axis=0) + 0.15 * ball / np.linalg.norm(ball, axis=1, keepdims=True)
    assert register(model, ball, 0.0175)[2] < TRACK_SHARE


def test_fused_centre_follows_a_door_swung_in_view(monkeypatch):
    # HeatUpTea, seed 0: the arm pulls the microwave door open by about 43 degrees in view of the cameras (steps
    # 82-105). Tracked, the door keeps every part seen of it, moved with it (measured: 1.9 cm off at step 127, no
    # restart, 14 moves tracked); started again from each view instead, only the part in view stays (9.7 cm, 14
    # restarts).
    def door_error(track: bool) -> tuple[float, int, int]:
        env = SceneGraphObservation(gym.make("sg_bench/HeatUpTea-v0", image_size=64), centroid="fused")
        base = env.unwrapped
        if not track:
            monkeypatch.setattr(FusedCentres, "tracks", lambda self, node, points, view: False)
        out = {}

        def look(obs, t):
            for i in np.flatnonzero(obs["sg_node_visible"]):
                node = env.nodes[i]
                if base.object_names[node.instance_id] == "microwave_door":
                    lo, hi = base.object_boxes()[node.instance_id - 1]
                    out["error"] = float(np.linalg.norm(obs["sg_node_centroid"][i] - (lo + hi) / 2))
                    out["restarts"] = int(env.graph.fused.restarts[i])
                    out["tracked"] = int(env.graph.fused.tracked[i])

        steps = {"t": 0}

        def on_step(step):
            steps["t"] += 1
            look(step.next_obs, steps["t"])
            if steps["t"] == 127:
                raise StopIteration

        try:
            run_episode(env, make_expert(env), 0, on_reset=lambda obs, info: look(obs, 0), on_step=on_step)
        except StopIteration:
            pass
        env.close()
        return out["error"], out["restarts"], out["tracked"]

    error, restarts, tracked = door_error(track=True)
    assert error < 0.045 and restarts == 0 and tracked >= 10, (error, restarts, tracked)
    error, restarts, tracked = door_error(track=False)
    assert error > 0.08 and restarts >= 5 and tracked == 0, "the setup: without tracking the door restarts"


def test_fused_points_per_node_are_bounded():
    # A floor seen from a camera sliding over it: every view shows new ground, 4096 interior pixels a view.
    h = w = 64
    k = np.array([[64.0, 0, 32], [0, 64.0, 32], [0, 0, 1]])
    mask = np.ones((h, w), bool)
    fused = FusedCentres(max_nodes=2, max_voxels=300)
    counts, sides = [], []
    for step in range(12):
        t = np.eye(4)
        t[:3, :3] = np.diag([1.0, -1.0, -1.0])
        t[:3, 3] = [0.4 * step, 0.0, 1.0]
        added = fused.update(np.ones((h, w), np.float32), k, t, 10.0, [(1, mask, mask_window(mask))])
        assert list(added) == [1]
        counts.append(fused.voxel_count(1))
        sides.append(float(fused.voxel[1]))
    assert max(counts) <= 300 and sides[-1] >= 4 * sides[0], f"voxels {counts}, sides {sides}"
    assert fused.voxel_count(0) == 0 and fused.restarts[1] == 0, "a static floor never moved"
    np.testing.assert_allclose(fused.centre(1), [0.4 * 11 / 2, 0.0, 0.0], atol=0.02)
    assert fused.last_view[1].depth.size <= h * w
    one = FusedCentres(max_nodes=1)
    one.update(np.ones((h, w), np.float32), k, t, 10.0, [(0, mask, mask_window(mask))])
    assert one.voxel_count(0) <= MAX_POINTS, "a view adds at most MAX_POINTS points"


def test_fused_points_are_cleared_at_reset():
    env = SceneGraphObservation(FakeCameraEnv(), centroid="fused")
    first, _ = env.reset(seed=0)
    for dx in (0.3, 0.2):
        env.step(np.array([dx]))
    assert len(env.graph.fused.keys) and env.graph.fused.voxel_count(node_of(env, "plate")) > 0
    env.unwrapped.objects["cube"] = (0.1, 0.1, 0.05, 0.1)
    again, _ = env.reset(seed=0)  # the cube stays where it was moved; the plate is out of view
    assert len(env.nodes) == 1 and env.graph.fused.voxel_count(0) > 0, "the cube's first view, from scratch"
    assert env.graph.fused.voxel_count(1) == 0 and np.isnan(env.graph.fused.lo[1]).all()
    assert env.graph.fused.restarts.sum() == 0
    fresh, _ = SceneGraphObservation(FakeCameraEnv({"cube": (0.1, 0.1, 0.05, 0.1)}), centroid="fused").reset(seed=0)
    np.testing.assert_array_equal(again["sg_node_centroid"], fresh["sg_node_centroid"])


def test_a_known_size_completes_a_box_on_the_sides_no_view_bounded():
    # The plate (x in [0.7, 0.9], y in [0.1, 0.3]) first seen cut by the frame's right edge at x 0.8.
    def plate_centre(sizes):
        env = SceneGraphObservation(FakeCameraEnv(), centroid="fused", sizes=sizes)
        env.reset(seed=0)
        obs, *_ = env.step(np.array([0.3]))
        plate = node_of(env, "plate")
        return obs["sg_node_centroid"][plate], env.graph.fused.bound[plate]

    known, bound = plate_centre({"plate": (0.2, 0.2, 0.02)})
    assert list(bound) == [True, True, True, False, True, True], "the frame's edge cuts the plate's high x side"
    assert abs(known[0] - 0.8) < 0.01 and abs(known[1] - 0.2) < 0.01, f"known size: {known}"
    unknown, _ = plate_centre({})
    assert unknown[0] < 0.77, "the setup: without the size, the centre of the part seen"
    # A flat cube (x, y in [-0.1, 0.1]) partly under a plate held 30 cm high (x from 0.05): the cube's side there
    # stays unbound.
    env = SceneGraphObservation(FakeCameraEnv({"cube": (0.0, 0.0, 0.1, 0.02), "plate": (0.15, 0.0, 0.1, 0.3)}),
                                centroid="fused", sizes={"cube": (0.2, 0.2, 0.02)})
    obs, _ = env.reset(seed=0)
    cube = node_of(env, "cube")
    assert list(env.graph.fused.bound[cube][[0, 3]]) == [True, False]
    assert abs(obs["sg_node_centroid"][cube][0]) < 0.01, obs["sg_node_centroid"][cube]
    assert env.graph.fused.hi[cube][0] < 0.04, "the setup: the points end before the plate"


def test_beside_marks_pixels_next_to_a_nearer_mask_or_the_frame_edge_only():
    depth = np.full((32, 32), 2.0, np.float32)
    label = np.zeros((32, 32), np.uint16)
    label[8:24, 8:16], label[8:24, 16:24] = 1, 2  # node 0 to the left of node 1
    depth[8:24, 16:24] = 1.0  # node 1 is nearer
    view = FrameView(depth, label, np.zeros_like(label, bool), np.zeros_like(label, bool), np.eye(4),
                     (32.0, 32.0, 16.0, 16.0))
    near = beside(view)
    assert near[12, 15] and near[12, 12] and not near[12, 9], "node 0's pixels within reach of the nearer node 1"
    assert not near[12, 16:20].any(), "node 1 ends where it does: node 0 lies behind it"
    assert near[0].all() and near[:, -1].all(), "the frame's edge"


def test_spread_keeps_every_kth_item_of_each_run_at_most_most_a_run():
    rng = np.random.default_rng(0)
    for _ in range(300):
        sizes, most = rng.integers(0, 300, rng.integers(1, 20)), int(rng.integers(1, 100))
        kept = spread(sizes, most)
        starts = np.cumsum(sizes) - sizes
        for k, (start, size) in enumerate(zip(starts, sizes, strict=True)):
            mine = kept[(kept >= start) & (kept < start + size)] - start
            stride = max(-(-size // most), 1)
            np.testing.assert_array_equal(mine, np.arange(0, size, stride), err_msg=f"run {k} of {sizes}, {most}")
            assert len(mine) <= most
        assert np.all(np.diff(kept) > 0)  # in order, each once


def test_completed_puts_a_known_plan_side_where_the_views_bounded_it():
    # Points of a 0.40 x 0.10 x 0.30 box; the views bounded both x sides, the low y side and the bottom.
    x, y, z = np.meshgrid(np.linspace(0, 0.4, 27), np.linspace(0, 0.1, 7), np.linspace(0, 0.3, 21))
    points = np.c_[x.ravel(), y.ravel(), z.ravel()]
    fused = FusedCentres(max_nodes=1)
    fused._add(np.zeros(len(points), np.int64), points)
    fused.lo[0], fused.hi[0] = points.min(axis=0), points.max(axis=0)
    fused.sizes[0] = (0.5, 0.4, 0.5)  # the 0.4 side along x, where both sides were seen: 0.5 along y
    fused.bound[0] = [True, True, True, True, False, False]
    lo, hi = (box[0] for box in fused.completed([0]))
    np.testing.assert_allclose(lo, [0.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(hi, [0.4, 0.5, 0.5], atol=1e-6)
    fused.bound[0] = False  # no side bounded: the remainder half to each side, the centre where it was
    lo, hi = (box[0] for box in fused.completed([0]))
    np.testing.assert_allclose((lo + hi) / 2, [0.2, 0.05, 0.15], atol=1e-6)
    # Every side bounded, the views along +x, 0.5 long: the front is what they saw, the rest is the hidden back.
    fused.bound[0], fused.look[0], fused.sizes[0] = True, (1.0, 0.0), (0.1, 0.5, 0.3)
    lo, hi = (box[0] for box in fused.completed([0]))
    np.testing.assert_allclose(lo, [0.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(hi, [0.5, 0.1, 0.3], atol=1e-6)


def test_bad_known_sizes_are_refused_with_the_fix():
    with pytest.raises(ValueError, match="set centroid='fused'"):
        SceneGraphObservation(FakeCameraEnv(), sizes={"plate": (0.2, 0.2, 0.02)})
    for bad in ({"plate": (0.2, -0.2, 0.02)}, {"plate": (0.2, 0.2)}, {"plate": "big"}, {"plate": (0.2, True, 1)}):
        with pytest.raises(ValueError, match="three positive sizes in metres"):
            SceneGraphObservation(FakeCameraEnv(), centroid="fused", sizes=bad)
    with pytest.raises(ValueError, match="given twice"):
        SceneGraphObservation(FakeCameraEnv(), centroid="fused", sizes=[("plate", 1, 1, 1), ("plate", 2, 2, 2)])
    config = SceneGraphObservation(FakeCameraEnv(), centroid="fused", sizes={"plate": (0.2, 0.2, 0.02)}).config
    assert config.sizes == (("plate", 0.2, 0.2, 0.02),)
    assert config.memory_graph_fields()["sizes"] == (("plate", 0.2, 0.2, 0.02),)
    assert "sizes" not in SceneGraphObservation(FakeCameraEnv(), centroid="fused").config.memory_graph_fields()


def test_known_sizes_place_a_shelf_whose_top_no_view_shows():
    # FeedGiraffe, seed 0: the bookshelf's top lies above the wrist camera's frame in every view (measured over
    # seeds 0-2: 4.3 cm off at the median without its size, 0.6 cm with it; benchmarks/centroid_fusion.py).
    errors = {}
    for sizes in (False, True):
        env = SceneGraphObservation(gym.make("sg_bench/FeedGiraffe-v0", image_size=64), centroid="fused")
        if sizes:
            env = SceneGraphObservation(gym.make("sg_bench/FeedGiraffe-v0", image_size=64), centroid="fused",
                                        sizes=env.unwrapped.object_sizes())
        base, out = env.unwrapped, []

        def look(obs, env=env, base=base, out=out):
            for i in np.flatnonzero(obs["sg_node_visible"]):
                node = env.nodes[i]
                if base.object_names[node.instance_id] == "bookshelf":
                    truth = base.object_centers()[node.instance_id - 1]
                    out.append(float(np.linalg.norm(obs["sg_node_centroid"][i] - truth)))

        run_episode(env, make_expert(env), 0, on_reset=lambda obs, info, look=look: look(obs),
                    on_step=lambda step, look=look: look(step.next_obs))
        errors[sizes] = float(np.median(out))
        env.close()
    assert errors[False] > 0.03, f"the setup: {errors[False]:.3f} m without the size"
    assert errors[True] < 0.015, f"{errors[True]:.3f} m with the size"


def test_a_bad_centroid_estimator_is_refused_with_the_choices():
    with pytest.raises(ValueError, match=r"centroid='mean': choose one of \('frame', 'fused'\)"):
        SceneGraphObservation(FakeCameraEnv(), centroid="mean")
    with pytest.raises(ValueError, match="use edge_hold=0 with it"):
        SceneGraphObservation(FakeCameraEnv(), centroid="fused", edge_hold=0.05)
    assert "centroid" not in SceneGraphObservation(FakeCameraEnv()).config.memory_graph_fields()
    assert SceneGraphObservation(FakeCameraEnv(), centroid="fused").config.memory_graph_fields()["centroid"] == "fused"


def test_crop_squares_pads_each_box_to_a_square_that_may_leave_the_image():
    boxes = np.array([[0.25, 0.5, 0.5, 0.625],  # 16 x 8 px in 64 x 64: 16 * 1.1 -> 18, centred on (36, 24)
                      [0.5, 0.51, 0.5, 0.51],  # under a pixel: at least 4 px
                      [0.0, 0.1, 0.0, 0.1]])  # at the corner: the square starts outside the image
    np.testing.assert_array_equal(crop_squares(boxes, 64, 64), [[27, 15, 18], [30, 30, 4], [-1, -1, 8]])
    np.testing.assert_array_equal(crop_squares(boxes[2], 48, 64), [[-2, -1, 8]])  # 6.4 x 4.8 px, centre (2.4, 3.2)
    rgb = np.random.default_rng(0).integers(0, 255, (48, 64, 3), dtype=np.uint8)
    for box, square in zip(boxes, crop_squares(boxes, 48, 64).tolist(), strict=True):  # the batch, box by box
        np.testing.assert_array_equal(crop_resize(rgb, box, 8, square=square), crop_resize(rgb, box, 8))


def test_image_ops_use_area_interpolation_and_replicate_edges():
    stripes = np.zeros((64, 64, 3), np.uint8)
    stripes[:, ::2] = 255  # one-pixel stripes: nearest-neighbour shrinking keeps only one colour
    crop = crop_resize(stripes, np.array([0.25, 0.75, 0.25, 0.75]), 16, pad=0.0)
    assert crop.shape == (16, 16, 3) and np.abs(crop.astype(int) - 128).max() <= 1
    assert np.abs(resize(stripes, 32).astype(int) - 128).max() <= 1
    ramp = np.repeat(np.arange(64, dtype=np.uint8)[None, :, None], 64, 0).repeat(3, 2)
    edge = crop_resize(ramp, np.array([0.0, 0.125, 0.4, 0.6]), 16, pad=0.0)  # the square leaves the image
    assert edge[:, 0].max() == 0 and edge[:, -1].min() > 5, "left of the image: column 0 replicated"
    mask = np.zeros((5, 5), bool)
    mask[1:4, 1:4] = True
    mask[0, 2] = True
    expected = np.zeros((5, 5), bool)
    expected[1:3, 2] = True  # 4-neighbour erosion: the centre and the pixel below the spike
    np.testing.assert_array_equal(erode(mask), expected)


@pytest.mark.parametrize("env_id, instruction, camera, names", [
    ("dm_control/cartpole-swingup-v0", "swing up the pole on the cart", "fixed", ("cart", "pole_1")),
    ("dm_control/manipulator-bring_ball-v0", "bring the ball to the target", "fixed", ("ball", "target_ball")),
])
def test_dm_control_suite_envs_through_shimmy(env_id, instruction, camera, names):
    shimmy = pytest.importorskip("shimmy")
    gym.register_envs(shimmy)
    env = SceneGraphObservation(gym.make(env_id), instruction=instruction, camera=camera, image_size=64)
    obs, info = env.reset(seed=0)
    assert env.entities == list(names) and env.entity_objects == {n: [n] for n in names}
    assert info["sg_num_nodes"] == len(names) and env.observation_space.contains(obs)
    physics = env.unwrapped._env.physics if hasattr(env.unwrapped, "_env") else env.unwrapped.physics
    model, data = physics.model.ptr, physics.data.ptr
    seen = {}
    for _ in range(3):
        for i in np.flatnonzero(obs["sg_node_visible"]):
            node = env.nodes[i]
            name = env.adapter.instance_names[node.instance_id]
            seen[name] = env.entities[node.entity]
            # A seen surface of the body: inside the bounding sphere of one of its geoms (the cart is 0.4 m wide).
            geoms = np.flatnonzero(model.geom_bodyid == node.instance_id)
            gap = np.linalg.norm(data.geom_xpos[geoms] - obs["sg_node_centroid"][i], axis=1) - model.geom_rbound[geoms]
            assert gap.min() < 0.01, name
        obs, *_ = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs)
    assert seen == {n: n for n in names}, "each body is its own entity, and each gets a node"
    env.close()


def test_an_instruction_that_names_no_object_warns_with_the_objects(capsys, tmp_path):
    from sg_bench.cli import main

    with pytest.warns(UserWarning, match="names none of the objects.*fingertip.*give an instruction"):
        env = SceneGraphObservation(gym.make("Reacher-v5"), instruction="pick up the banana", camera="free",
                                    image_size=32)
    assert env.entities == [] and not env.graph.has_entities
    env.close()
    with pytest.warns(UserWarning, match="names none"):
        assert main(["view", "Reacher-v5", "--instruction", "pick up the banana", "--size", "32",
                     "--out", str(tmp_path / "v.png")]) != 0
    assert "names none of the objects" in capsys.readouterr().err
    assert not (tmp_path / "v.png").exists()


# ------------------------------------------------------------------ fused centres: motion evidence
# A synthetic camera 1 m above the floor looking straight down (64 x 64 px, f = 64 px): pixel (row, col) at depth d
# is the world point (cam_x + (col + 0.5 - 32) / 64 * d, -(row + 0.5 - 32) / 64 * d, 1 - d).
K64 = np.array([[64.0, 0, 32], [0, 64.0, 32], [0, 0, 1]])


def down_camera(x: float) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = np.diag([1.0, -1.0, -1.0])
    t[:3, 3] = [x, 0.0, 1.0]
    return t


def column_x(cam_x: float, depth: float = 1.0) -> np.ndarray:
    """World x of each of the 64 columns' rays at `depth`."""
    return cam_x + (np.arange(64) + 0.5 - 32) / 64 * depth


def fuse(fused: FusedCentres, depth: np.ndarray, mask: np.ndarray, cam_x: float) -> list[int]:
    return list(fused.update(depth.astype(np.float32), K64, down_camera(cam_x), 10.0,
                             [(0, mask, mask_window(mask))]))


def test_fused_centre_of_a_grille_does_not_restart_at_its_depth_edges(monkeypatch):
    # A static grille (bars 1.6 cm wide at 1 m, about a pixel; gaps showing its back 40 cm further), one object,
    # seen from a camera sliding under half a pixel a step: every bar's edge is a depth edge, where a voxel's point
    # falls into the pixel beside it.
    def run():
        fused = FusedCentres(max_nodes=1)
        mask = np.zeros((64, 64), bool)
        mask[16:48, 12:52] = True
        for step in range(12):
            cam_x = 0.007 * step
            bar = np.floor(column_x(cam_x) / 0.016).astype(int) % 2 == 0
            depth = np.full((64, 64), 5.0)
            depth[16:48, 12:52] = np.where(bar, 1.0, 1.4)[12:52]
            fuse(fused, depth, mask, cam_x)
        return fused

    assert run().restarts[0] == 0, "a static object never starts again"
    monkeypatch.setattr("sg_bench.wrappers.perception.fusion.EDGE_SLOPE", 1e9)  # depth edges judged like any pixel
    assert run().restarts[0] > 0, "the setup: judged at its depth edges, the grille seems to move"


def test_a_view_too_thin_to_fuse_still_sees_through_an_object_that_moved_away():
    whole = np.zeros((64, 64), bool)
    whole[20:44, 20:44] = True
    sliver = np.zeros((64, 64), bool)
    sliver[20:44, 50:52] = True  # 2 px wide: no interior points
    for old_place_depth, moved in ((3.0, True), (0.5, False)):  # the floor seen there now; or an occluder
        fused = FusedCentres(max_nodes=1)
        depth = np.full((64, 64), 3.0)
        depth[whole] = 1.0
        assert fuse(fused, depth, whole, 0.0) == [0]
        depth = np.full((64, 64), 3.0)
        depth[20:44, 20:44] = old_place_depth
        depth[sliver] = 1.0
        assert fuse(fused, depth, sliver, 0.0) == [], "the sliver adds no points"
        assert fused.restarts[0] == int(moved) and (fused.centre(0) is None) == moved


def test_an_old_point_beside_the_new_mask_is_evidence_too():
    # A 75 cm panel seen whole, then swung away about its left end (a door): the new view shows only that end, 4 px
    # wide. Where the panel was, the view now sees the floor (it moved) or an occluder in front (no evidence).
    whole = np.zeros((64, 64), bool)
    whole[20:44, 8:56] = True
    hinge = np.zeros((64, 64), bool)
    hinge[20:44, 8:12] = True
    for old_place_depth, moved in ((3.0, True), (0.5, False)):
        fused = FusedCentres(max_nodes=1)
        assert fuse(fused, np.where(whole, 1.0, 3.0), whole, 0.0) == [0]
        depth = np.full((64, 64), 3.0)
        depth[20:44, 12:56] = old_place_depth
        depth[hinge] = 1.0
        assert fuse(fused, depth, hinge, 0.0) == [0], "the hinge end adds points"
        assert fused.restarts[0] == int(moved), f"the old place at {old_place_depth} m"
        if moved:
            assert fused.hi[0, 0] < -0.1, "started again from the hinge end alone"


def test_a_frames_interior_points_are_each_masks_even_where_masks_overlap():
    depth = np.full((64, 64), 2.0, np.float32)
    depth[30:40, 5:25] = 1.0
    depth[0, :] = np.nan  # no depth
    a = np.zeros((64, 64), bool)
    a[0:16, 0:24] = True  # cut by the frame's top and left edges
    b = np.zeros((64, 64), bool)
    b[28:44, 4:26] = True  # a band of two depths: the outliers of the median's band drop
    c = np.zeros((64, 64), bool)
    c[10:30, 20:40] = True  # overlaps a
    per_px = 1 / 128.0

    def each(seen):
        out = []
        for _, mask, (r0, r1, c0, c1) in seen:
            rows, cols, z, good = interior_points(depth, mask, 10.0, (r0, r1, c0, c1), (r1 - r0 + c1 - c0) * per_px)
            out.append({(r + max(r0 - 1, 0), q + max(c0 - 1, 0)) for r, q in zip(rows[good], cols[good], strict=True)})
        return out

    for masks in ((a, b), (a, b, c)):
        seen = [(2 * k + 1, m, mask_window(m)) for k, m in enumerate(masks)]
        view = FrameView.of(depth, K64, down_camera(0.0), seen)
        assert view.overlap == (len(masks) == 3)
        rows, cols, z, owner, counts = view.interior_points(seen, 10.0, per_px)
        got = [{(r, q) for r, q, o in zip(rows, cols, owner, strict=True) if o == k} for k in range(len(masks))]
        assert got == each(seen) and list(counts) == [len(g) for g in got]
        assert np.array_equal(z, depth[rows, cols]) and np.all(np.diff(owner) >= 0)
        assert all(len(g) > 20 for g in got) and all(depth[r, q] == 1.0 for r, q in got[1])
    shared = {(r, q) for r in range(11, 15) for q in range(21, 23)}  # both masks' interiors
    assert shared <= got[0] and shared <= got[2], "a pixel of two masks counts for both"
    assert len(FusedCentres(max_nodes=1).update(depth, K64, down_camera(0.0), 10.0, [])) == 0, "a frame of no node"


def test_a_cut_view_far_from_the_box_restarts_a_small_object_but_not_a_fixture():
    # The first view: the object's part x in [0, width] (cut by the frame's right edge when the object is long).
    # The second: only its far end in view, cut by the frame's left edge, 0.5 m further along.
    for width, restarted in ((0.08, True), (0.4, False)):
        fused = FusedCentres(max_nodes=1)
        cols = np.flatnonzero((column_x(0.0) >= 0.0) & (column_x(0.0) <= width))
        mask = np.zeros((64, 64), bool)
        mask[28:36, cols] = True  # 12 cm across y
        depth = np.where(mask, 1.0, 3.0)
        fuse(fused, depth, mask, 0.0)
        far = np.zeros((64, 64), bool)
        far[28:36, :6] = True  # at the frame's left edge, x about 0.5 + width
        cam_x = 0.5 + width + 0.45
        fuse(fused, np.where(far, 1.0, 3.0), far, cam_x)
        assert fused.restarts[0] == int(restarted), f"width {width}"
        if not restarted:
            assert fused.hi[0, 0] > 0.85, "the fixture's box grows to the part now in view"


def test_fused_centre_of_a_cup_seen_from_one_side_lies_on_its_axis():
    # A cylinder (r 3.5 cm, 9 cm tall, like the tea cup) 0.4 m in front of a camera looking along +x at half its
    # height: only its near half is in view, whose box's middle lies r / 2 short of the axis.
    r, height, axis_x = 0.035, 0.09, 0.4
    t = np.eye(4)
    t[:3, :3] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # camera x, y, z: -y, -z, +x
    t[:3, 3] = [0.0, 0.0, height / 2]
    rows, cols = np.mgrid[0:64, 0:64]
    d = np.stack([(cols + 0.5 - 32) / 64, (rows + 0.5 - 32) / 64, np.ones((64, 64))], axis=-1) @ t[:3, :3].T
    # the ray (0, 0, h/2) + s d meets (x - axis_x)^2 + y^2 = r^2 at the smaller root s (= z-depth: d's camera z is 1)
    a, b, c = d[..., 0] ** 2 + d[..., 1] ** 2, -2 * axis_x * d[..., 0], axis_x ** 2 - r ** 2
    disc = b ** 2 - 4 * a * c
    s = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
    z = height / 2 + s * d[..., 2]
    mask = (disc > 0) & (z >= 0) & (z <= height)
    depth = np.where(mask, s, 5.0).astype(np.float32)
    fused = FusedCentres(max_nodes=1)
    assert list(fused.update(depth, K64, t, 10.0, [(0, mask, mask_window(mask))])) == [0]
    truth = np.array([axis_x, 0.0, height / 2])
    box_error = np.linalg.norm((fused.lo[0] + fused.hi[0]) / 2 - truth)
    error = np.linalg.norm(fused.centre(0) - truth)
    assert box_error > 0.015, f"the setup: the box of the near half lies {box_error:.3f} m short of the axis"
    assert error < 0.01 and error < box_error / 2, f"completed: {error:.3f} m off (the box: {box_error:.3f})"
