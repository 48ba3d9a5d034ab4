"""The frozen node appearance of the graph encoder: pretrained on the demos' crops, frozen, its features cached."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("diffusers")

torch.optim.AdamW([torch.zeros(1, requires_grad=True)])  # an optimiser before any render (see test_agents.py)

from sg_bench.agents import Agent, make_config, train  # noqa: E402
from sg_bench.agents.checkpoint import CheckpointError, read_checkpoint  # noqa: E402
from sg_bench.agents.config import config_to_dict  # noqa: E402
from sg_bench.agents.dataset import TrainingData, make_eval_env  # noqa: E402
from sg_bench.agents.encoders.appearance import APPEARANCE_KEYS, prepare_frozen_appearance  # noqa: E402
from sg_bench.agents.train import APPEARANCE_FILE, build_agent  # noqa: E402
from sg_bench.errors import ConfigError  # noqa: E402

ENV = "sg_bench/PineappleBowl-v0"


def frozen(method="scene_graph", **train_fields):
    cfg = make_config(method, "smoke", val_episodes=1, **train_fields)
    return replace(cfg, encoder=replace(cfg.encoder, appearance="frozen", appearance_steps=60))


def test_the_cached_features_are_what_the_frozen_cnn_gives_the_crops(store, tmp_path):
    cfg = frozen()
    cached, raw = TrainingData(store, cfg), TrainingData(store, cfg)
    torch.manual_seed(0)
    agent = build_agent(cfg, cached)
    before = {k: v.clone() for k, v in agent.encoder.crop_cnn.state_dict().items()}
    cpu_s = prepare_frozen_appearance(agent.encoder, cfg, [*cached.train_eps, *cached.val_eps], tmp_path / "a.pt")
    assert cpu_s > 0 and (tmp_path / "a.pt").exists()
    losses = json.loads((tmp_path / "a.json").read_text())["loss_every_50"]
    assert losses[-1] < losses[0], "the crop autoencoder's reconstruction error falls"
    assert any(not torch.equal(v, agent.encoder.crop_cnn.state_dict()[k]) for k, v in before.items())
    ep = cached.train_eps[0]
    assert "sg_node_crop" not in ep and ep["sg_node_appearance"].shape[:2] == ep["sg_node_mask"].shape
    # the same windows, once from the cache and once from the crops through the frozen CNN: the same encoding
    rows = cached.window_index()[::7][:8]
    agent.eval()
    with torch.no_grad():
        a = agent.encode(cached.batch(rows))
        b = agent.encode(raw.batch(rows))
    torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
    # a training step moves the policy and leaves the frozen CNN as it is
    agent.train()
    cnn = {k: v.clone() for k, v in agent.encoder.crop_cnn.state_dict().items()}
    opt = torch.optim.AdamW([p for p in agent.parameters() if p.requires_grad], lr=1e-2)
    head = agent.encoder.head[0].weight.clone()
    loss, _ = agent(cached.batch(rows))
    loss.backward()
    opt.step()
    assert all(torch.equal(v, agent.encoder.crop_cnn.state_dict()[k]) for k, v in cnn.items())
    assert not torch.equal(head, agent.encoder.head[0].weight)
    assert not any(p.requires_grad for p in agent.encoder.crop_cnn.parameters())


def test_a_frozen_appearance_run_resumes_exactly_loads_and_acts(store, tmp_path):
    cfg = frozen(steps=4, checkpoint_every=2, log_every=1)
    train(cfg, store, tmp_path / "straight", progress=False)
    train(cfg, store, tmp_path / "resumed", progress=False, stop_after=2)
    train(cfg, store, tmp_path / "resumed", progress=False)
    x, y = (read_checkpoint(tmp_path / d / "last.pt") for d in ("straight", "resumed"))
    assert all(torch.equal(x["model"][k], y["model"][k]) for k in x["model"])
    assert x["cpu_s"] > 0
    agent = Agent.from_checkpoint(tmp_path / "straight" / "last.pt", env_id=ENV)
    assert agent.cfg.encoder.appearance == "frozen"
    saved = torch.load(tmp_path / "straight" / APPEARANCE_FILE, weights_only=True)
    assert all(torch.equal(v, agent.encoder.crop_cnn.state_dict()[k]) for k, v in saved.items())
    env = make_eval_env(agent.cfg, ENV, image_size=32)  # at test time the CNN encodes the wrapper's crops
    obs, _ = env.reset(seed=100_000)
    agent.reset(seed=0)
    action = agent.select_action(obs)
    env.close()
    assert action.shape == env.action_space.shape and np.isfinite(action).all()
    # the same checkpoint under perception noise: the rows say which, and the noise reaches the graph
    from sg_bench.bench.results import ResultsLog
    from sg_bench.cli import main

    ckpt = str(tmp_path / "straight" / "last.pt")
    for level in ("oracle", "harsh"):
        assert main(["evaluate", "--checkpoint", ckpt, "--episodes", "1", "--perception-noise", level,
                     "--results", str(tmp_path / f"{level}.jsonl"), "--quiet"]) == 0
    clean, harsh = (ResultsLog(tmp_path / f"{lv}.jsonl").rows()[0] for lv in ("oracle", "harsh"))
    assert (clean["perception_noise"], harsh["perception_noise"]) == ("oracle", "harsh")
    assert harsh["config"]["graph_kwargs"]["noise"] == "harsh" and "noise" not in clean["config"]["graph_kwargs"]
    assert "--perception-noise harsh" in harsh["command"] and clean["config_hash"] != harsh["config_hash"]
    # ... and with a detector that reads RGB alone, trained on the store's own frames: the rows say which
    from sg_bench.data.graph_cache import frames_from_store
    from sg_bench.wrappers.perception.segmenter import train_segmenter

    net = tmp_path / "det" / "segmenter.pt"
    net.parent.mkdir()
    train_segmenter(*frames_from_store(store), net, steps=20, batch_size=8, width=8)
    learned = tmp_path / "learned.jsonl"
    assert main(["evaluate", "--checkpoint", ckpt, "--episodes", "1", "--detector", f"learned:{net}",
                 "--results", str(learned), "--quiet"]) == 0
    row = ResultsLog(learned).rows()[0]
    assert (row["perception_detector"], clean["perception_detector"]) == ("learned:det/segmenter.pt", "ground_truth")
    assert row["config"]["graph_kwargs"]["detector"] == f"learned:{net}" and "--detector" in row["command"]
    assert row["config_hash"] != clean["config_hash"] and row["perception_noise"] == "oracle"
    assert main(["evaluate", "--checkpoint", ckpt, "--detector", f"learned:{tmp_path / 'none.pt'}",
                 "--results", str(learned), "--quiet"]) == 2
    assert main(["evaluate", "--checkpoint", ckpt, "--detector", "yolo", "--results", str(learned), "--quiet"]) == 2
    assert len(ResultsLog(learned).rows()) == 1  # the refused runs wrote nothing
    # a resumed run whose appearance CNN file was replaced would cache other features: refused
    train(cfg, store, tmp_path / "tampered", progress=False, stop_after=2)
    torch.save({k: v + 1.0 for k, v in saved.items()}, tmp_path / "tampered" / APPEARANCE_FILE)
    with pytest.raises(CheckpointError, match="frozen appearance"):
        train(cfg, store, tmp_path / "tampered", progress=False)


@pytest.mark.parametrize("method, encoder, match", [
    ("rgb", {"appearance": "frozen"}, "needs the scene_graph encoder"),
    ("oracle_state", {"appearance": "frozen"}, "needs the scene_graph encoder"),
    ("scene_graph", {"appearance": "pretrained"}, "use one of"),
    ("scene_graph", {"appearance": "frozen", "appearance_steps": 0}, "appearance_steps"),
])
def test_a_frozen_appearance_it_cannot_serve_is_refused(method, encoder, match):
    cfg = make_config(method, "smoke")
    with pytest.raises(ConfigError, match=match):
        replace(cfg, encoder=replace(cfg.encoder, **encoder))


def test_the_graph_encoders_dinov2_features_are_not_pretrained_again():
    cfg = make_config("scene_graph", "smoke")
    dino = replace(cfg, obs=replace(cfg.obs, graph_kwargs=tuple(sorted({**cfg.obs.graph,
                                                                          "encoder": "dinov2:/x"}.items()))))
    with pytest.raises(ConfigError, match="dinov2"):
        replace(dino, encoder=replace(dino.encoder, appearance="frozen"))
    from sg_bench.agents.presets import with_dinov2

    quick = with_dinov2(make_config("scene_graph", "quick"), "/x")  # the tier's frozen crop CNN gives way
    assert quick.encoder.appearance == "learned" and quick.obs.graph["encoder"] == "dinov2:/x"


def test_the_learned_default_keeps_every_recorded_recipe_hash():
    d = config_to_dict(make_config("scene_graph", "smoke"))
    assert "appearance" not in d["encoder"] and "appearance_steps" not in d["encoder"]
    assert config_to_dict(make_config("scene_graph", "quick"))["encoder"]["appearance"] == "frozen"
    assert config_to_dict(frozen())["encoder"]["appearance"] == "frozen"
    assert set(APPEARANCE_KEYS) == {"sg_node_appearance", "sg_root_appearance"}
