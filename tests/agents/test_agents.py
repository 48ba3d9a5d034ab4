"""The agents, smoke tier on the CPU: build, train, act, save/load, ablations, PTP, schedulers."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import textwrap
from dataclasses import replace

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("diffusers")

# Create an optimiser before anything renders in this process (EGL rendering followed by the first import of
# triton segfaults; see test_render_then_train_process for the process that does it the other way round).
torch.optim.AdamW([torch.zeros(1, requires_grad=True)])

from sg_bench.agents import METHODS, Agent, make_config, train  # noqa: E402
from sg_bench.agents.checkpoint import CheckpointError, read_checkpoint  # noqa: E402
from sg_bench.agents.config import DiffusionConfig, EncoderConfig, ObsConfig, TrainConfig, override_config  # noqa: E402
from sg_bench.agents.dataset import TrainingData, make_eval_env  # noqa: E402
from sg_bench.agents.diffusion import DiffusionAgent, Normalizer, make_schedulers, select_candidate  # noqa: E402
from sg_bench.agents.diffusion.agent import FROZEN_FEATURES  # noqa: E402
from sg_bench.agents.encoders.rgb import resnet18_gn  # noqa: E402
from sg_bench.agents.train import cache_frozen_features, resume_config  # noqa: E402
from sg_bench.cli import main  # noqa: E402
from sg_bench.data.collect import collect  # noqa: E402
from sg_bench.envs import ALL_IDS  # noqa: E402
from sg_bench.errors import ConfigError  # noqa: E402

ENV = "sg_bench/PineappleBowl-v0"


def smoke(method, **train):
    cfg = make_config(method, "smoke", val_episodes=1, **train)
    return cfg


@pytest.mark.parametrize("method", sorted(METHODS))
def test_every_method_trains_and_acts(method, store, tmp_path):
    cfg = smoke(method, steps=3, checkpoint_every=3)
    summary = train(cfg, store, tmp_path / method, progress=False)
    assert summary["step"] == 3
    rows = (tmp_path / method / "loss.csv").read_text().splitlines()
    assert rows[0].startswith("step,minutes,cpu_minutes,loss") and len(rows) >= 2
    assert np.isfinite(float(rows[-1].split(",")[3]))
    agent = Agent.from_checkpoint(tmp_path / method / "last.pt", env_id=ENV)
    env = make_eval_env(agent.cfg, ENV, image_size=32)
    obs, _ = env.reset(seed=100_000)
    agent.reset(seed=0)
    actions = []
    for _ in range(cfg.diffusion.n_action_steps + 1):  # crosses a chunk boundary: two chunks predicted
        a = agent.select_action(obs)
        assert a.shape == env.action_space.shape and np.isfinite(a).all()
        actions.append(a)
        obs, *_ = env.step(a)
    env.close()
    normalised = agent.normalizer.normalize("action", torch.as_tensor(np.stack(actions)))
    assert normalised.abs().max() <= 1 + 1e-4  # clip_sample keeps every action in the demos' range


def _overfit(agent, batch, steps: int, lr: float) -> list[float]:
    """The training losses of `steps` AdamW steps on one fixed batch."""
    opt = torch.optim.AdamW(agent.parameters(), lr=lr)
    losses = []
    for _ in range(steps):
        loss, _ = agent(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    return losses


def test_loss_falls_when_overfitting(store):
    cfg = smoke("oracle_state")
    cfg = replace(cfg, diffusion=replace(cfg.diffusion, down_dims=(32, 64)),
                  encoder=replace(cfg.encoder, hidden=64, out_dim=32))
    data = TrainingData(store, replace(cfg, train=replace(cfg.train, val_episodes=0)), max_episodes=1)
    torch.manual_seed(0)
    agent = DiffusionAgent(cfg, data.stats(), data.shapes)
    agent.generator = torch.Generator().manual_seed(0)
    batch = data.batch(data.window_index()[:16])
    losses = _overfit(agent, batch, steps=150, lr=2e-3)
    assert np.mean(losses[-15:]) < 0.5 * np.mean(losses[:15]), (losses[:15], losses[-15:])


def test_bf16_autocast_covers_the_encoder_and_keeps_the_loss_and_weights_in_float32(store):
    cfg = smoke("rgb")
    data = TrainingData(store, replace(cfg, train=replace(cfg.train, val_episodes=0)), max_episodes=1)
    batch = data.batch(data.window_index()[:8])
    losses = {}
    for bf16 in (False, True):
        cfg_b = replace(cfg, train=replace(cfg.train, bf16=bf16))
        torch.manual_seed(0)
        agent = DiffusionAgent(cfg_b, data.stats(), data.shapes)
        agent.generator = torch.Generator().manual_seed(0)
        seen = []
        conv = next(m for m in agent.encoder.modules() if isinstance(m, torch.nn.Conv2d))
        conv.register_forward_hook(lambda _m, _i, out, seen=seen: seen.append(out.dtype))
        loss, _ = agent(batch)
        loss.backward()
        assert seen == [torch.bfloat16 if bf16 else torch.float32]
        assert loss.dtype == torch.float32 and conv.weight.grad.dtype == torch.float32
        assert torch.isfinite(conv.weight.grad).all() and conv.weight.grad.abs().sum() > 0
        losses[bf16] = float(loss.detach())
    assert losses[True] == pytest.approx(losses[False], rel=0.05)


def test_channels_last_is_the_same_rgb_network_in_another_layout(store, tmp_path):
    cfg = smoke("rgb")
    data = TrainingData(store, replace(cfg, train=replace(cfg.train, val_episodes=0)), max_episodes=1)
    batch = data.batch(data.window_index()[:4])
    agents = []
    for channels_last in (False, True):
        torch.manual_seed(0)
        agents.append(DiffusionAgent(replace(cfg, encoder=replace(cfg.encoder, channels_last=channels_last)),
                                     data.stats(), data.shapes))
    plain, fast = agents
    conv = next(m for m in fast.encoder.modules() if isinstance(m, torch.nn.Conv2d))
    assert conv.weight.is_contiguous(memory_format=torch.channels_last)
    assert not next(m for m in plain.encoder.modules() if isinstance(m, torch.nn.Conv2d)).weight.is_contiguous(
        memory_format=torch.channels_last)
    for agent in agents:
        agent.eval()
    with torch.no_grad():
        a, b = plain.encode(batch), fast.encode(batch)
    assert torch.allclose(a, b, atol=1e-5), float((a - b).abs().max())
    # it trains, saves and loads in that layout
    summary = train(replace(fast.cfg, train=replace(fast.cfg.train, steps=2, checkpoint_every=2)), store,
                    tmp_path / "run", progress=False)
    assert summary["step"] == 2
    loaded = Agent.from_checkpoint(tmp_path / "run" / "last.pt", env_id=ENV)
    conv = next(m for m in loaded.encoder.modules() if isinstance(m, torch.nn.Conv2d))
    assert loaded.cfg.encoder.channels_last and conv.weight.is_contiguous(memory_format=torch.channels_last)


def test_save_load_gives_identical_actions_for_a_seed(store, tmp_path):
    train(smoke("scene_graph", steps=2, checkpoint_every=2), store, tmp_path, progress=False)
    a, b = (Agent.from_checkpoint(tmp_path / "last.pt") for _ in range(2))
    env = make_eval_env(a.cfg, ENV, image_size=32)
    obs, _ = env.reset(seed=100_001)
    acts = {}
    for name, agent, seed in (("a", a, 7), ("b", b, 7), ("c", b, 8)):
        agent.reset(seed=seed)
        acts[name] = np.stack([agent.select_action(obs) for _ in range(3)])
    env.close()
    np.testing.assert_array_equal(acts["a"], acts["b"])
    assert not np.allclose(acts["a"], acts["c"])  # the seed drives the sampling noise
    snap = Agent.from_checkpoint(tmp_path / "snapshots" / "step_0000002.pt")
    ema_sd, snap_sd = a.state_dict(), snap.state_dict()
    assert all(torch.equal(ema_sd[k], snap_sd[k]) for k in ema_sd)  # the snapshot holds the EMA weights


def test_resume_equals_an_uninterrupted_run(store, tmp_path):
    cfg = smoke("oracle_state", steps=6, checkpoint_every=3, log_every=1)
    train(cfg, store, tmp_path / "straight", progress=False)
    train(cfg, store, tmp_path / "resumed", progress=False, stop_after=3)
    assert read_checkpoint(tmp_path / "resumed" / "last.pt")["step"] == 3
    train(cfg, store, tmp_path / "resumed", progress=False)
    x, y = (read_checkpoint(tmp_path / d / "last.pt") for d in ("straight", "resumed"))
    assert x["step"] == y["step"] == 6
    for k in x["model"]:
        assert torch.equal(x["model"][k], y["model"][k]), k
    losses = [[r.split(",")[3] for r in (tmp_path / d / "loss.csv").read_text().splitlines()[1:]]
              for d in ("straight", "resumed")]
    assert losses[0] == losses[1] and len(losses[0]) == 6
    # sessions.csv: one row per call that trained (a finished run called again trains nothing, logs nothing)
    train(cfg, store, tmp_path / "resumed", progress=False)
    with open(tmp_path / "resumed" / "sessions.csv") as f:
        sessions = list(csv.DictReader(f))
    assert [(r["from_step"], r["threads"], r["eval_workers"]) for r in sessions] == [("0", "1", "1"), ("3", "1", "1")]
    assert sessions[0]["torch"] == torch.__version__ and len(sessions[0]["git_commit"]) in (40, len("unknown"))


def test_an_evaluation_cut_off_by_a_kill_is_redone_on_resume(store, tmp_path, monkeypatch):
    """A kill during the in-training evaluation that follows a checkpoint used to leave that step without a
    point on the learning curve; the resumed run evaluates it first, and rows past the checkpoint are dropped."""
    import importlib

    train_mod = importlib.import_module("sg_bench.agents.train")  # the package exports a `train` function too
    calls = []

    def fake_eval(agent, ema, data, threads, snapshot=None, workers=1):
        calls.append(agent.cfg.train.steps)
        return [{"success": True, "subtasks_completed": 2}], 0.0, 0.0

    monkeypatch.setattr(train_mod, "_in_training_eval", fake_eval)
    cfg = smoke("oracle_state", steps=4, checkpoint_every=2, eval_every=2)
    train(cfg, store, tmp_path, progress=False, stop_after=2)
    evals = tmp_path / "evals.csv"
    header = evals.read_text().splitlines()[0]
    evals.write_text(header + "\n")  # killed after the step-2 checkpoint, before its evaluation row was written
    train(cfg, store, tmp_path, progress=False)
    steps = [int(line.split(",")[0]) for line in evals.read_text().splitlines()[1:]]
    assert steps == [2, 4] and len(calls) == 3
    evals.write_text(evals.read_text() + "6,9.0,9.0,1,1.000,2.000,0.0,0.0\n")  # a row past the last checkpoint
    train(cfg, store, tmp_path, progress=False)  # already finished: nothing trained or evaluated again
    assert [int(line.split(",")[0]) for line in evals.read_text().splitlines()[1:]] == [2, 4] and len(calls) == 3


def test_evaluation_on_two_processes_gives_the_in_process_records(store, tmp_path):
    """workers=2: each spawned process loads the checkpoint and runs its seeds; the records are the in-process
    ones (the seed fixes the scene and the noise) but for their timings, in seed order."""
    from sg_bench.agents.evaluate import evaluate

    cfg = smoke("oracle_state", steps=2, checkpoint_every=2)
    train(cfg, store, tmp_path, progress=False)
    snap = tmp_path / "snapshots" / "step_0000002.pt"
    agent = Agent.from_checkpoint(snap)
    timing = {"wall_s", "policy_ms", "env_ms", "perception_ms"}
    serial = evaluate(agent, ENV, 3, progress=False)
    parallel = evaluate(agent, ENV, 3, progress=False, workers=2, checkpoint=snap)
    assert [r["seed"] for r in parallel] == [r["seed"] for r in serial] == [100000, 100001, 100002]
    assert [{k: v for k, v in r.items() if k not in timing} for r in parallel] == \
        [{k: v for k, v in r.items() if k not in timing} for r in serial]
    assert all(r["steps"] > 0 and r["checkpoint_step"] == 2 for r in parallel)
    with pytest.raises(ConfigError, match="needs the agent's checkpoint file"):
        evaluate(agent, ENV, 2, progress=False, workers=2)
    with pytest.raises(ConfigError, match="workers=0"):
        evaluate(agent, ENV, 2, progress=False, workers=0)


def test_in_training_evaluation_on_worker_processes(store, tmp_path):
    """threads=2: the in-training evaluation runs on two processes from the step's EMA snapshot, counts their CPU
    time, and leaves training's weights and RNG streams as a run without evaluations has them."""
    cfg = smoke("oracle_state", steps=4, checkpoint_every=2, eval_every=2, eval_episodes=2, log_every=1)
    train(cfg, store, tmp_path / "eval", progress=False, threads=2)
    train(replace(cfg, train=replace(cfg.train, eval_every=0)), store, tmp_path / "plain", progress=False, threads=2)
    rows = (tmp_path / "eval" / "evals.csv").read_text().splitlines()[1:]
    assert [r.split(",")[0] for r in rows] == ["2", "4"]
    assert all(r.split(",")[3] == "2" and float(r.split(",")[6]) > 0 for r in rows)  # workers' CPU counted
    # ... in the evaluation's column only: training's CPU clock skips this process's share, not the workers'
    cpu = [float(r.split(",")[2]) for r in (tmp_path / "eval" / "loss.csv").read_text().splitlines()[1:]]
    assert cpu == sorted(cpu) and cpu[0] >= 0 and cpu[-1] > 0
    assert all(float(r.split(",")[7]) > 0 for r in rows)  # eval_wall_minutes: the evaluation's own wall time
    x, y = (read_checkpoint(tmp_path / d / "last.pt") for d in ("eval", "plain"))
    for k in x["model"]:
        assert torch.equal(x["model"][k], y["model"][k]), k
    train(cfg, store, tmp_path / "skip", progress=False, threads=2, evaluations=False)  # the same run, no evaluations
    assert not (tmp_path / "skip" / "evals.csv").exists()
    z = read_checkpoint(tmp_path / "skip" / "last.pt")
    assert all(torch.equal(x["model"][k], z["model"][k]) for k in x["model"])
    # one torch thread (the weights a run on one thread gets) and the evaluations on two processes
    one = replace(cfg, train=replace(cfg.train, steps=2))
    train(one, store, tmp_path / "one", progress=False, threads=1, eval_workers=2)
    row = (tmp_path / "one" / "evals.csv").read_text().splitlines()[1].split(",")
    assert row[0] == "2" and row[3] == "2" and float(row[6]) > 0
    assert read_checkpoint(tmp_path / "one" / "snapshots" / "step_0000002.pt")["weights"] == "ema"
    with pytest.raises(ConfigError, match="eval_workers=0"):
        train(one, store, tmp_path / "zero", progress=False, eval_workers=0)
    assert not (tmp_path / "zero").exists()


def test_a_second_trainer_on_the_same_run_is_refused(store, tmp_path):
    """Two sweeps over one cell must not write one run folder: the second is refused, naming the first; once the
    first is gone (released, or killed: the kernel drops its flock) the run trains."""
    from sg_bench.data.errors import StoreError
    from sg_bench.data.lock import WriterLock

    cfg = smoke("oracle_state", steps=2, checkpoint_every=1)
    (tmp_path / "run").mkdir()
    holder = WriterLock(tmp_path / "run").acquire()  # another trainer, as far as the lock can tell
    with pytest.raises(StoreError, match=r"run is being written by pid \d+"):
        train(cfg, store, tmp_path / "run", progress=False)
    assert not (tmp_path / "run" / "last.pt").exists()
    holder.release()
    assert train(cfg, store, tmp_path / "run", progress=False)["step"] == 2


def test_checkpoint_refuses_another_env_or_config(store, tmp_path):
    cfg = smoke("oracle_state", steps=1, checkpoint_every=1)
    train(cfg, store, tmp_path, progress=False)
    with pytest.raises(CheckpointError, match="trained on sg_bench/PineappleBowl-v0, not sg_bench/FeedAnimals-v0"):
        Agent.from_checkpoint(tmp_path / "last.pt", env_id="sg_bench/FeedAnimals-v0")
    other = replace(cfg, train=replace(cfg.train, lr=5e-4))
    with pytest.raises(CheckpointError, match=r"differs in \['train'\]|train\.lr"):
        Agent.from_checkpoint(tmp_path / "last.pt", config=other)
    with pytest.raises(CheckpointError, match="another config"):
        train(other, store, tmp_path, progress=False)  # resuming a run under another config


def test_missing_statistic_is_an_error():
    norm = Normalizer({"action": {"min": np.zeros(2), "max": np.ones(2)}})
    x = torch.tensor([[0.0, 1.0], [0.5, 0.25]])
    np.testing.assert_allclose(norm.normalize("action", x), [[-1, 1], [0, -0.5]])
    np.testing.assert_allclose(norm.unnormalize("action", norm.normalize("action", x)), x, atol=1e-6)
    with pytest.raises(KeyError, match="no normalisation statistics for 'proprio'"):
        norm.normalize("proprio", x)
    cfg = smoke("oracle_state")
    shapes = {"proprio": (22,), "state": (14,), "action": (7,)}
    with pytest.raises(KeyError, match=r"statistics missing for \['state'\]"):
        DiffusionAgent(cfg, {k: {"min": np.zeros(v), "max": np.ones(v)} for k, v in shapes.items() if k != "state"},
                       shapes)


def test_ddim_from_the_ddpm_config_reproduces_add_noise():
    ddpm, ddim = make_schedulers(make_config("scene_graph", "quick"))
    assert ddpm.config.num_train_timesteps == 100 and ddpm.config.beta_schedule == "squaredcos_cap_v2"
    assert ddim.config.clip_sample and len(ddim.timesteps) == 10
    g = torch.Generator().manual_seed(0)
    x, noise = torch.randn(5, 16, 7, generator=g), torch.randn(5, 16, 7, generator=g)
    t = torch.tensor([0, 10, 50, 90, 99])
    np.testing.assert_allclose(ddpm.add_noise(x, noise, t), ddim.add_noise(x, noise, t), atol=1e-6)
    ac = ddpm.alphas_cumprod[t].view(-1, 1, 1)
    np.testing.assert_allclose(ddpm.add_noise(x, noise, t), ac.sqrt() * x + (1 - ac).sqrt() * noise, atol=1e-5)
    assert float(ddpm.alphas_cumprod[-1]) < 1e-3 < float(ddpm.alphas_cumprod[0])


def test_ptp_window_holds_past_then_future(store):
    cfg = smoke("ptp")
    d = cfg.diffusion
    assert (d.n_past_actions, d.exec_offset, d.window) == (3, 3, 3 + d.horizon)
    data = TrainingData(store, cfg)
    actions = data.train_eps[0]["action"]
    t = 5
    batch = data.batch(np.array([[0, t]]))
    steps = np.clip(np.arange(t - 3, t + d.horizon), 0, len(actions) - 1)
    np.testing.assert_array_equal(batch["action"][0].numpy(), actions[steps])  # past 3, then the current step on
    np.testing.assert_array_equal(batch["action"][0, d.exec_offset].numpy(), actions[t])
    assert batch["proprio"].shape[1] == d.n_obs_steps  # the long history
    agent = DiffusionAgent(cfg, data.stats(), data.shapes)
    _, logs = agent(data.batch(data.window_index()[:4]))
    assert {"loss_past", "loss_future"} <= set(logs)
    dp = smoke("oracle_state").diffusion  # Diffusion Policy: the window starts at the oldest observation
    assert (dp.exec_offset, dp.window) == (dp.n_obs_steps - 1, dp.horizon)


def test_ptp_trains_on_cached_frozen_features_equal_to_the_live_encoder(store):
    cfg = smoke("ptp")
    data = TrainingData(store, cfg)
    torch.manual_seed(0)
    agent = DiffusionAgent(cfg, data.stats(), data.shapes).eval()
    live = agent.encode(data.batch(np.array([[0, 4], [1, 0]])))
    cache_frozen_features(agent, data)
    assert set(data.train_eps[0]) == {"action", FROZEN_FEATURES}  # the images are gone: the head reads the cache
    cached = agent.encode(data.batch(np.array([[0, 4], [1, 0]])))
    np.testing.assert_allclose(cached.numpy(), live.numpy(), atol=1e-5)
    assert not any(p.requires_grad for p in agent.encoder.parameters())


def test_ptp_selects_the_candidate_whose_past_matches():
    executed = torch.zeros(4, 2)
    executed[-2:] = torch.tensor([[1.0, 1.0], [2.0, 2.0]])  # two executed steps, the oldest first
    cands = torch.zeros(3, 4, 2)
    cands[0, -2:] = 5.0
    cands[1, -2:] = executed[-2:] + 0.1
    cands[2, :2] = 9.0  # its mismatch is only in steps that were never executed
    cands[2, -2:] = executed[-2:] + 0.05
    assert select_candidate(cands, executed, 2) == 2
    assert select_candidate(cands, executed, 4) == 1  # the whole past counts once it was executed
    assert select_candidate(cands, executed, 0) == 0  # nothing executed yet: the first sample


def _graph_batch(n=4, t=2, b=1, seed=0):
    rng = np.random.default_rng(seed)
    obs = {"proprio": torch.as_tensor(rng.normal(size=(b, t, 22)), dtype=torch.float32),
           "sg_root_crop": torch.as_tensor(rng.integers(0, 255, (b, t, 8, 8, 3)), dtype=torch.uint8),
           "sg_node_crop": torch.as_tensor(rng.integers(0, 255, (b, t, n, 8, 8, 3)), dtype=torch.uint8),
           "sg_node_mask": torch.tensor([1, 1, 1, 0] * (b * t)).view(b, t, n),
           "sg_node_visible": torch.tensor([1, 0, 1, 0] * (b * t)).view(b, t, n),  # node 1: out of view
           "sg_node_bbox": torch.as_tensor(rng.uniform(size=(b, t, n, 4)), dtype=torch.float32),
           "sg_node_centroid": torch.as_tensor(rng.normal(size=(b, t, n, 3)), dtype=torch.float32),
           "sg_node_entity": torch.tensor([0, 1, 1, -1] * (b * t)).view(b, t, n)}
    obs["sg_node_bbox"][:, :, 1] = 0.0
    return obs


def _graph_agent(method):
    cfg = smoke(method)
    obs = _graph_batch()
    shapes = {k: tuple(v.shape[2:]) for k, v in obs.items()} | {"action": (7,)}
    stats = {"action": {"min": -np.ones(7), "max": np.ones(7)}, "proprio": {"min": -np.ones(22), "max": np.ones(22)},
             "sg_node_centroid": {"min": -np.ones(3), "max": np.ones(3)}}
    torch.manual_seed(0)
    return DiffusionAgent(cfg, stats, shapes).eval(), obs


def _changed(method, edit):
    agent, obs = _graph_agent(method)
    edited = {k: v.clone() for k, v in obs.items()}
    edit(edited)
    with torch.no_grad():
        return not torch.allclose(agent.encode(obs), agent.encode(edited), atol=1e-6)


def _move_centroid(obs):
    obs["sg_node_centroid"][:, :, 0] += 0.7


def _move_box(obs):
    obs["sg_node_bbox"][:, :, 0] = torch.tensor([0.1, 0.3, 0.6, 0.9])


def _alter_out_of_view_node(obs):
    obs["sg_node_centroid"][:, :, 1] += 0.9
    obs["sg_node_crop"][:, :, 1] = 255 - obs["sg_node_crop"][:, :, 1]


def test_each_ablation_removes_what_it_claims():
    assert _changed("scene_graph", _move_centroid) and _changed("scene_graph", _move_box)
    assert _changed("scene_graph", _alter_out_of_view_node)  # with memory, an out-of-view node counts
    assert not _changed("sg_no_3d", _move_centroid) and _changed("sg_no_3d", _move_box)
    assert not _changed("sg_no_location", _move_centroid) and not _changed("sg_no_location", _move_box)
    assert not _changed("visible_objects", _alter_out_of_view_node) and _changed("visible_objects", _move_centroid)


def test_presets_differ_only_where_the_method_does():
    sg = make_config("scene_graph", "quick")
    for m in ("sg_no_3d", "sg_no_location", "visible_objects"):
        other = make_config(m, "quick")
        assert (other.encoder, other.diffusion, other.train) == (sg.encoder, sg.diffusion, sg.train)
        assert other.obs != sg.obs and other.obs.graph_kwargs != sg.obs.graph_kwargs
    assert make_config("oracle_state", "quick").obs.obs_mode == "state"
    assert make_config("rgb", "paper").diffusion.down_dims == (256, 512, 1024)


@pytest.mark.parametrize("bad, match", [
    (lambda: DiffusionConfig(n_action_steps=16), "n_action_steps=16 must be in"),
    (lambda: DiffusionConfig(prediction_type="v"), "prediction_type='v'"),
    (lambda: DiffusionConfig(down_dims=(30, 64)), "divisible by n_groups"),
    (lambda: ObsConfig(obs_mode="state", scene_graph=True), "set obs_mode='rgbd'"),
    (lambda: EncoderConfig(kind="dino"), "use one of"),
    (lambda: TrainConfig(warmup_steps=20, steps=10), "warmup_steps=20"),
    (lambda: make_config("scene_graph", "tiny"), "tier='tiny'"),
    (lambda: make_config("graph", "quick"), "method='graph'"),
])
def test_config_errors_say_what_to_change(bad, match):
    with pytest.raises(ValueError, match=match):
        bad()


def test_render_then_train_process(tmp_path):
    """A process that renders with EGL first and then builds an optimiser and trains (the hazard's order)."""
    code = textwrap.dedent("""
        import gymnasium as gym, numpy as np, sg_bench
        env = gym.make("sg_bench/PineappleBowl-v0", image_size=32)
        obs, _ = env.reset(seed=0)
        assert obs["wrist_rgb"].std() > 0
        import torch
        from sg_bench.agents import make_config
        from sg_bench.agents.diffusion import DiffusionAgent
        shapes = {"proprio": (22,), "action": (7,), "wrist_rgb": (32, 32, 3)}
        stats = {k: {"min": -np.ones(v), "max": np.ones(v)} for k, v in shapes.items() if k != "wrist_rgb"}
        agent = DiffusionAgent(make_config("rgb", "smoke"), stats, shapes)
        opt = torch.optim.AdamW(agent.parameters(), lr=1e-3)
        batch = {"proprio": torch.zeros(2, 2, 22), "wrist_rgb": torch.as_tensor(np.stack([[obs["wrist_rgb"]] * 2] * 2)),
                 "action": torch.zeros(2, 8, 7)}
        loss, _ = agent(batch); loss.backward(); opt.step()
        obs, *_ = env.step(env.action_space.sample())
        print("ok", float(loss))
    """)
    env = {**os.environ, "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, f"exit {proc.returncode}: {proc.stderr[-2000:]}"
    assert proc.stdout.startswith("ok")


def test_train_verb_runs_resumes_and_names_what_ptp_needs(store, tmp_path, capsys):
    args = ["train", "--method", "oracle_state", "--data", str(store), "--tier", "smoke", "--out", str(tmp_path / "r"),
            "--steps", "2", "--quiet"]
    assert main(args) == 0
    assert "at step 2 of 2" in capsys.readouterr().out
    assert main([*args[:-2], "4", "--quiet"]) == 2  # another --steps is another config: refused, not reused
    assert "another config" in capsys.readouterr().err
    assert main(["train", "--method", "ptp", "--data", str(store), "--tier", "quick",
                 "--out", str(tmp_path / "p")]) == 2
    assert "--frozen-from" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # argparse's refusal: exit 2 with the reason
        main([*args, "--eval-workers", "0"])
    assert "--eval-workers: must be at least 1, got 0" in capsys.readouterr().err


def test_set_overrides_a_preset_field_and_refuses_unknown_ones():
    cfg = override_config(make_config("oracle_state", "quick"),
                          ["diffusion.prediction_type=sample", "train.lr=3e-4", "diffusion.down_dims=[64,128,256]"])
    assert (cfg.diffusion.prediction_type, cfg.train.lr, cfg.diffusion.down_dims) == ("sample", 3e-4, (64, 128, 256))
    assert cfg.encoder == make_config("oracle_state", "quick").encoder
    with pytest.raises(ConfigError, match="no field 'lrate'"):
        override_config(cfg, ["train.lrate=1"])
    with pytest.raises(ConfigError, match="unknown section 'optim'"):
        override_config(cfg, ["optim.lr=1"])
    with pytest.raises(ConfigError, match="section.field=value"):
        override_config(cfg, ["lr=1"])
    with pytest.raises(ConfigError, match="prediction_type='v'"):
        override_config(cfg, ["diffusion.prediction_type=v"])


def test_set_on_the_train_verb_is_recorded_in_the_checkpoint(store, tmp_path):
    out = tmp_path / "r"
    assert main(["train", "--method", "oracle_state", "--data", str(store), "--tier", "smoke", "--out", str(out),
                 "--steps", "2", "--set", "diffusion.prediction_type=sample", "--quiet"]) == 0
    assert resume_config(out).diffusion.prediction_type == "sample"


def test_resnet18_width():
    """Width 64 is torchvision's ResNet-18 itself; the quick tier's narrower one keeps its topology."""
    (full, f_full), (narrow, f_narrow) = resnet18_gn(64), resnet18_gn(16)
    assert sum(p.numel() for p in full.parameters()) == 11_176_512  # torchvision resnet18 without its fc
    x = torch.rand(2, 3, 58, 58)
    assert full(x).shape == (2, f_full) == (2, 512) and narrow(x).shape == (2, f_narrow) == (2, 128)
    convs = [m for m in narrow.modules() if isinstance(m, torch.nn.Conv2d)]
    assert len(convs) == len([m for m in full.modules() if isinstance(m, torch.nn.Conv2d)]) == 20
    assert make_config("rgb", "quick").encoder.resnet_width == 16
    assert make_config("rgb", "paper").encoder.resnet_width == 64
    assert make_config("scene_graph", "quick").encoder.resnet_width == 64  # unused by graph encoders: left default


# Every task, every observation kind: the state MLP, the cameras' ResNet (Spot: front and hand cameras), the
# scene-graph encoder (visible_objects and the ablations read the same keys through the same encoder) and PTP's
# long-history transformer; PineappleBowl runs every method in test_every_method_trains_and_acts.
OTHER_TASKS = tuple(e for e in ALL_IDS if e != ENV)


@pytest.fixture(scope="module")
def task_stores(tmp_path_factory):
    root = tmp_path_factory.mktemp("tasks")
    out = {}
    for env_id in OTHER_TASKS:
        out[env_id] = root / env_id.split("/")[1]
        collect(env_id, 2, out[env_id], workers=1, image_size=32, progress=False)
    return out


@pytest.mark.parametrize("method", ("oracle_state", "rgb", "scene_graph", "ptp"))
@pytest.mark.parametrize("env_id", OTHER_TASKS)
def test_each_observation_kind_trains_and_acts_in_every_task(env_id, method, task_stores, tmp_path):
    cfg = smoke(method, steps=2, checkpoint_every=2)
    assert train(cfg, task_stores[env_id], tmp_path / "run", progress=False)["step"] == 2
    agent = Agent.from_checkpoint(tmp_path / "run" / "last.pt", env_id=env_id)
    env = make_eval_env(agent.cfg, env_id, image_size=32)
    obs, _ = env.reset(seed=100_000)
    if method in ("rgb", "ptp"):
        cams = sorted(k for k in obs if k.endswith("_rgb"))
        assert sorted(agent.encoder.image_keys) == cams
        assert len(cams) == (2 if env_id.startswith(("sg_bench/Throw", "sg_bench/Heat")) else 1)  # Spot: front, hand
    agent.reset(seed=0)
    for _ in range(cfg.diffusion.n_action_steps + 1):
        a = agent.select_action(obs)
        assert a.shape == env.action_space.shape and np.isfinite(a).all()
        obs, *_ = env.step(a)
    env.close()


def test_base_frame_centroids_are_the_spot_envs_own_body_frame():
    """`centroids_in_base_frame` from the world positions and the proprio's odometry pose gives what a Spot env
    built with ``state_frame="body"`` reports for the same objects; absent nodes stay 0."""
    import gymnasium as gym

    from sg_bench.agents.frames import centroids_in_base_frame

    spot = "sg_bench/ThrowTrash-v0"
    world, body = gym.make(spot, obs_mode="state"), gym.make(spot, obs_mode="state", state_frame="body")
    parts = world.unwrapped.proprio_parts()
    at = sum(size for name, size in parts[:[n for n, _ in parts].index("base_pose")])
    (w, _), (b, _) = world.reset(seed=4), body.reset(seed=4)
    action = world.action_space.sample() * 0
    action[:3] = [0.8, 0.3, 0.5]  # walk and turn, so that the base is off the origin and turned
    for _ in range(30):
        (w, *_), (b, *_) = world.step(action), body.step(action)
    world.close(), body.close()
    n = len(w["state"]) // 7
    pos = torch.as_tensor(w["state"][:7 * n].reshape(n, 7)[:, :3])
    got = centroids_in_base_frame(pos, torch.ones(n), torch.as_tensor(w["proprio"]), at)
    np.testing.assert_allclose(got.numpy(), b["state"][:7 * n].reshape(n, 7)[:, :3], atol=1e-4)
    assert abs(float(w["proprio"][at + 2])) > 0.1 and np.abs(got.numpy() - pos.numpy()).max() > 0.5
    hidden = centroids_in_base_frame(pos, torch.tensor([1.0] + [0.0] * (n - 1)), torch.as_tensor(w["proprio"]), at)
    assert torch.equal(hidden[1:], torch.zeros(n - 1, 3)) and torch.equal(hidden[0], got[0])


def test_a_graph_agent_reads_base_frame_centroids_in_training_and_at_test(task_stores, store, tmp_path):
    from sg_bench.agents.frames import centroids_in_base_frame

    spot = "sg_bench/ThrowTrash-v0"
    cfg = override_config(smoke("scene_graph", steps=2, checkpoint_every=2),
                          ["obs.centroid_frame=body", "obs.centroid_symlog=0.5"])
    data = TrainingData(task_stores[spot], cfg)
    stats = data.stats()["sg_node_centroid"]
    at = int(stats["base_pose_at"])
    assert at == 10  # arm (6), gripper (1), base velocity (3), then the base pose
    ep = data.train_eps[0]
    turned = centroids_in_base_frame(*(torch.as_tensor(ep[k]) for k in ("sg_node_centroid", "sg_node_mask",
                                                                        "proprio")), at).numpy()
    present = ep["sg_node_mask"] > 0
    assert np.all(stats["min"] <= turned[present].min(0) + 1e-6)  # the statistics are the turned centroids'
    assert np.all(stats["max"] >= turned[present].max(0) - 1e-6)
    train(cfg, task_stores[spot], tmp_path / "run", progress=False)
    agent = Agent.from_checkpoint(tmp_path / "run" / "last.pt", env_id=spot)
    assert agent.base_pose_at == 10 and float(agent.stats()["sg_node_centroid"]["symlog"]) == 0.5
    env = make_eval_env(agent.cfg, spot, image_size=32)
    obs, _ = env.reset(seed=100_000)
    action = env.action_space.sample() * 0
    action[:3] = [0.8, 0.3, 0.5]  # off the origin and turned: the frames differ
    for _ in range(20):
        obs, *_ = env.step(action)
    batch = {k: torch.as_tensor(np.asarray(v))[None, None] for k, v in obs.items()}
    seen = agent._normalized(batch)["sg_node_centroid"][0, 0]
    want = agent.normalizer.normalize("sg_node_centroid", centroids_in_base_frame(
        batch["sg_node_centroid"], batch["sg_node_mask"], batch["proprio"].float(), 10))[0, 0]
    assert torch.allclose(seen, want) and not torch.allclose(
        seen, agent.normalizer.normalize("sg_node_centroid", batch["sg_node_centroid"].float())[0, 0])
    agent.reset(seed=0)
    assert np.isfinite(agent.select_action(obs)).all()
    env.close()
    with pytest.raises(ConfigError, match="has no base_pose part"):
        TrainingData(store, cfg).stats()
    for bad, why in ((["obs.centroid_frame=body", "obs.scene_graph=false", "obs.graph_kwargs=[]"], "reads no graph"),
                     (["obs.centroid_symlog=0.5", 'obs.graph_kwargs=[["drop", ["centroid"]], ["memory", true]]'],
                      "reads no graph"),
                     (["obs.centroid_frame=body", 'obs.proprio_drop=["base_pose"]'], "out of proprio_drop"),
                     (["obs.centroid_frame=up"], "use one of")):
        with pytest.raises(ConfigError, match=why):
            override_config(smoke("scene_graph"), bad)


def test_graph_methods_train_and_act_on_frozen_dinov2_features(store, tmp_path):
    """The paper tier's appearance: a local DINOv2 checkpoint (a tiny random one here), cached by the offline graph
    pass under its own key, projected per token by the encoder; the eval wrapper builds the same encoder."""
    transformers = pytest.importorskip("transformers")
    from sg_bench.agents.presets import with_dinov2
    from sg_bench.data.graph_cache import cache_dir
    from sg_bench.wrappers.graph_core import SceneGraphConfig

    ckpt = tmp_path / "dinov2-tiny"
    transformers.Dinov2Model(transformers.Dinov2Config(
        hidden_size=32, num_hidden_layers=1, num_attention_heads=2, intermediate_size=64, image_size=56,
        patch_size=14)).save_pretrained(ckpt)
    cfg = with_dinov2(smoke("sg_no_3d", steps=2, checkpoint_every=2), str(ckpt))
    assert dict(cfg.obs.graph_kwargs) == {"drop": ("centroid",), "encoder": f"dinov2:{ckpt}", "memory": True}
    assert train(cfg, store, tmp_path / "run", progress=False)["step"] == 2
    graph_cfg = SceneGraphConfig(**dict(cfg.obs.graph_kwargs))
    assert cache_dir(store, graph_cfg) != cache_dir(store, SceneGraphConfig(drop=("centroid",)))  # its own cache
    assert any(cache_dir(store, graph_cfg).glob("*.npz"))
    agent = Agent.from_checkpoint(tmp_path / "run" / "last.pt", env_id=ENV)
    assert agent.encoder.embedded and not hasattr(agent.encoder, "crop_cnn")
    env = make_eval_env(agent.cfg, ENV, image_size=32)
    obs, _ = env.reset(seed=100_000)
    assert obs["sg_node_embedding"].shape == (8, 32) and "sg_node_crop" not in obs
    agent.reset(seed=0)
    assert np.isfinite(agent.select_action(obs)).all()
    env.close()
    with pytest.raises(ValueError, match="graph methods only"):
        with_dinov2(make_config("rgb", "smoke"), str(ckpt))


def test_spatial_softmax_reads_where_the_bright_spot_is():
    """Each keypoint is the expected (x, y) of its heat map: a single hot pixel on the right of a 4x4 map puts a
    sharpened keypoint at x = +1, whatever the map's other values."""
    from sg_bench.agents.encoders.rgb import SpatialSoftmax

    pool = SpatialSoftmax(channels=1, keypoints=1)
    with torch.no_grad():
        pool.conv.weight.fill_(1.0)
        pool.conv.bias.zero_()
        pool.log_temperature.fill_(-4.0)  # temperature e^-4: close to an argmax
    x = torch.zeros(2, 1, 4, 4)
    x[0, 0, 1, 3] = 1.0  # row 1, rightmost column
    x[1, 0, 3, 0] = 1.0  # bottom-left corner
    out = pool(x)
    assert out.shape == (2, 2)
    assert torch.allclose(out[0], torch.tensor([1.0, -1 / 3]), atol=1e-3)
    assert torch.allclose(out[1], torch.tensor([-1.0, 1.0]), atol=1e-3)


def test_rgb_keypoint_trunk_shapes_and_hash_stability():
    """`pool`, `stages` and `keypoints` were added after runs were recorded: at their defaults they are left out of
    the config dict (so every older run folder and recipe hash is unchanged); set, they are in it and round-trip."""
    from sg_bench.agents.config import config_from_dict, config_to_dict, override_config

    net, feats = resnet18_gn(16, stages=3, pool="spatial_softmax", keypoints=8)
    assert net(torch.rand(2, 3, 58, 58)).shape == (2, feats) == (2, 16)
    cfg = make_config("rgb", "quick")
    assert "pool" not in config_to_dict(cfg)["encoder"] and "stages" not in config_to_dict(cfg)["encoder"]
    changed = override_config(cfg, ["encoder.pool=spatial_softmax", "encoder.stages=3"])
    d = config_to_dict(changed)
    assert d["encoder"]["pool"] == "spatial_softmax" and d["encoder"]["stages"] == 3 and "keypoints" not in d["encoder"]
    assert config_from_dict(d) == changed and config_from_dict(config_to_dict(cfg)) == cfg
    with pytest.raises(ConfigError, match="pool="):
        override_config(cfg, ["encoder.pool=max"])


# ------------------------------------------------------------------------------ the chunk head (ACT-style)
def _chunk_cfg(method="oracle_state", decay=-1.0, **train):
    cfg = smoke(method, **train)
    return replace(cfg, diffusion=replace(cfg.diffusion, head="chunk", ensemble_decay=decay))


def test_the_chunk_head_fits_trains_resumes_and_loads(store, tmp_path):
    cfg = _chunk_cfg(decay=0.1)
    data = TrainingData(store, replace(cfg, train=replace(cfg.train, val_episodes=0)), max_episodes=1)
    torch.manual_seed(0)
    agent = DiffusionAgent(cfg, data.stats(), data.shapes)
    batch = data.batch(data.window_index()[:16])
    losses = _overfit(agent, batch, steps=100, lr=3e-3)
    assert np.mean(losses[-10:]) < 0.5 * np.mean(losses[:10]), "L1 on the window falls when overfitting"
    a, b = agent.sample_window(batch, 2), agent.sample_window(batch, 2)
    assert torch.equal(a, b) and torch.equal(a[:, 0], a[:, 1]), "deterministic: no noise, no sampling"
    # through the trainer: resumes like the diffusion head, and loads with its config
    run = _chunk_cfg(decay=0.1, steps=4, checkpoint_every=2, log_every=1)
    train(run, store, tmp_path / "straight", progress=False)
    train(run, store, tmp_path / "resumed", progress=False, stop_after=2)
    train(run, store, tmp_path / "resumed", progress=False)
    x, y = (read_checkpoint(tmp_path / d / "last.pt") for d in ("straight", "resumed"))
    assert all(torch.equal(x["model"][k], y["model"][k]) for k in x["model"])
    loaded = Agent.from_checkpoint(tmp_path / "straight" / "last.pt", env_id=ENV)
    assert (loaded.cfg.diffusion.head, loaded.cfg.diffusion.ensemble_decay) == ("chunk", 0.1)
    with pytest.raises(CheckpointError):  # another head is another config
        Agent.from_checkpoint(tmp_path / "straight" / "last.pt", config=smoke("oracle_state", steps=4))


def test_temporal_ensembling_averages_the_live_windows_as_act_does(store):
    cfg = _chunk_cfg(decay=0.5)
    data = TrainingData(store, replace(cfg, train=replace(cfg.train, val_episodes=0)), max_episodes=1)
    agent = DiffusionAgent(cfg, data.stats(), data.shapes).eval()
    d = cfg.diffusion
    future = d.window - d.exec_offset
    windows = [torch.rand(d.window, agent.action_dim) * 2 - 1 for _ in range(future + 2)]
    calls = iter(windows)
    agent.sample_window = lambda obs, n=1: next(calls)[None, None]
    env = make_eval_env(cfg, ENV, image_size=32)
    obs, _ = env.reset(seed=100_000)
    agent.reset(seed=0)
    got = [agent.select_action(obs) for _ in range(future + 2)]
    env.close()
    for t, action in enumerate(got):  # by hand: windows started at s <= t still covering t, oldest weight 1
        live = [s for s in range(t + 1) if t - s < future]
        w = np.exp(-0.5 * np.arange(len(live)))
        want = sum(wi * windows[s][d.exec_offset + t - s].numpy() for wi, s in zip(w, live, strict=True)) / w.sum()
        np.testing.assert_allclose(action, agent.normalizer.unnormalize("action", torch.as_tensor(want)).numpy(),
                                   rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("bad, match", [
    (lambda: DiffusionConfig(head="act"), "head='act': use one of"),
    (lambda: DiffusionConfig(ensemble_decay=0.01), "ensemble_decay=0.01 needs head='chunk'"),
    (lambda: DiffusionConfig(head="chunk", backbone="transformer", n_past_actions=2, n_candidates=3,
                             horizon=16, n_action_steps=4), "chunk head is deterministic"),
])
def test_a_wrong_head_config_is_refused(bad, match):
    with pytest.raises(ValueError, match=match):
        bad()


def test_the_default_head_keeps_every_recorded_recipe_hash():
    from sg_bench.agents.config import config_to_dict

    for method in METHODS:
        d = config_to_dict(make_config(method, "quick"))["diffusion"]
        assert "head" not in d and "ensemble_decay" not in d
    assert config_to_dict(_chunk_cfg())["diffusion"]["head"] == "chunk"


# ------------------------------------------------------------------------------------- the training budget
def test_a_budget_follows_the_data_within_its_bounds():
    from sg_bench.tiers import TIERS, Budget

    assert Budget(500).resolve(10_000, 64) == 500, "a fixed budget ignores the store"
    assert Budget(500, epochs=10).resolve(10_000, 64) == 1563, "ceil(10 x 10000 / 64)"
    assert Budget(500, epochs=1).resolve(6_400, 64) == 500, "at least steps"
    assert Budget(500, epochs=100, max_steps=2_000).resolve(10_000, 64) == 2_000, "at most max_steps"
    assert Budget(500, epochs=10).resolve(None, 64) == 500, "no store yet: steps"
    for bad, match in ((lambda: Budget(0), "at least 1 step"), (lambda: Budget(10, epochs=0), "positive"),
                       (lambda: Budget(10, max_steps=5), "below steps")):
        with pytest.raises(ValueError, match=match):
            bad()
    for bad, match in ((lambda: Budget(10, evals=0), "between 1 and steps=10"),
                       (lambda: Budget(10, evals=11), "between 1 and steps=10")):
        with pytest.raises(ValueError, match=match):
            bad()
    assert Budget(500, evals=6).eval_every(12_467, default=2_000) == 2_078, "ceil(12467 / 6)"
    assert Budget(500).eval_every(12_467, default=2_000) == 2_000, "no evals: the tier's period"
    quick = TIERS["quick"]
    assert quick.budget == Budget(12_000, epochs=40, max_steps=30_000, evals=6)
    assert quick.budget_lowdim == Budget(8_000, epochs=40, max_steps=30_000, evals=6)
    assert TIERS["paper"].budget.epochs == 200


def test_the_quick_tier_spreads_six_evaluations_over_any_schedule_and_freezes_the_graphs_appearance():
    quick = make_config("scene_graph", "quick")
    assert (quick.train.steps, quick.train.eval_every) == (12_000, 2_000)
    assert make_config("oracle_state", "quick").train.eval_every == 1_334, "ceil(8000 / 6)"
    longer = make_config("scene_graph", "quick", steps=30_000)
    assert (longer.train.eval_every, longer.train.warmup_steps) == (5_000, 200)
    assert make_config("scene_graph", "quick", steps=30_000, eval_every=7).train.eval_every == 7, "given wins"
    for method in ("scene_graph", "visible_objects", "sg_no_3d", "sg_no_location"):
        assert make_config(method, "quick").encoder.appearance == "frozen", method
    for method in ("rgb", "ptp", "oracle_state"):
        assert make_config(method, "quick").encoder.appearance == "learned", method
    assert make_config("scene_graph", "smoke").encoder.appearance == "learned", "smoke keeps the cheap default"


def test_the_quick_tier_trains_the_camera_method_alone_in_bf16_and_channels_last():
    rgb, ptp = make_config("rgb", "quick"), make_config("ptp", "quick")
    assert (rgb.train.bf16, rgb.encoder.channels_last) == (True, True)
    assert (ptp.train.bf16, ptp.encoder.channels_last) == (False, False), "PTP keeps the tier's encoder and train"
    for method in ("scene_graph", "visible_objects", "oracle_state"):
        cfg = make_config(method, "quick")
        assert (cfg.train.bf16, cfg.encoder.channels_last) == (False, False), method
    plain = make_config("rgb", "smoke")
    assert (plain.train.bf16, plain.encoder.channels_last) == (False, False), "only a tier that says so"


def test_the_budget_and_fingerprint_remember_checked_attributes_until_an_episode_changes(store, tmp_path,
                                                                                         monkeypatch):
    import shutil

    from sg_bench.agents.dataset import count_train_windows
    from sg_bench.data.store import EpisodeStore, StoreError

    copy = tmp_path / "store"
    shutil.copytree(store, copy)
    cfg = smoke("oracle_state")
    windows, fingerprint = count_train_windows(copy, cfg), EpisodeStore(copy).fingerprint()
    opened = []
    real = EpisodeStore.open_episode
    monkeypatch.setattr(EpisodeStore, "open_episode", lambda self, name, split="episodes": (
        opened.append(name), real(self, name, split))[1])
    assert count_train_windows(copy, cfg) == windows and opened == [], "unchanged episodes are not opened again"
    assert EpisodeStore(copy).fingerprint() == fingerprint and opened == []
    first = EpisodeStore(copy).episodes()[0]
    meta = copy / "episodes" / first / "zarr.json"
    doc = json.loads(meta.read_text())
    doc["attributes"]["steps"] += 5  # edited behind the store's back: its checksum no longer matches
    meta.write_text(json.dumps(doc))
    with pytest.raises(StoreError, match="changed since it was written"):
        count_train_windows(copy, cfg)
    assert opened == [first], "only the changed episode is read again"


def test_an_epoch_budget_counts_the_stores_training_windows(store, tmp_path):
    from sg_bench.agents.dataset import count_train_windows, with_budget
    from sg_bench.data.store import EpisodeStore
    from sg_bench.tiers import TIERS, Budget

    cfg = smoke("oracle_state")
    windows = len(TrainingData(store, cfg).window_index("train"))
    assert count_train_windows(store, cfg) == windows > 0
    assert with_budget(cfg, store) == cfg, "the smoke tier's budget is fixed"
    epoch_tier = replace(TIERS["smoke"], budget_lowdim=Budget(1, epochs=3, max_steps=10_000))
    original = TIERS["smoke"]
    try:
        TIERS["smoke"] = epoch_tier
        resolved = with_budget(cfg, store)
        assert resolved.train.steps == -(-3 * windows // cfg.train.batch_size)
        assert resolved.train.eval_every == cfg.train.eval_every, "no evals in the budget: the tier's period"
        TIERS["smoke"] = replace(epoch_tier, budget_lowdim=Budget(1, epochs=3, max_steps=10_000, evals=1))
        assert with_budget(cfg, store).train.eval_every == resolved.train.steps, "one evaluation, at the end"
        assert with_budget(cfg, tmp_path / "not_collected_yet") == cfg
        held_out = replace(cfg, train=replace(cfg.train, val_episodes=len(EpisodeStore(store).episodes())))
        assert with_budget(held_out, store) == held_out, "no training window: TrainingData refuses it, not this"
    finally:
        TIERS["smoke"] = original


# ------------------------------------------------------------------------------ proprioception parts hidden


def test_a_keep_mask_hides_dimensions_whatever_their_value():
    norm = Normalizer({"proprio": {"min": np.zeros(3), "max": np.ones(3), "keep": np.array([True, False, True])}})
    x = torch.tensor([[0.0, 0.3, 1.0], [1.0, 57.0, 0.5]])
    np.testing.assert_allclose(norm.normalize("proprio", x), [[-1, 0, 1], [1, 0, 0]])
    assert norm.stats()["proprio"]["keep"].tolist() == [True, False, True]
    with pytest.raises(ValueError, match="cannot be unnormalised"):
        norm.unnormalize("proprio", x)
    with pytest.raises(ValueError, match="keep mask for 'proprio' has shape"):
        Normalizer({"proprio": {"min": np.zeros(3), "max": np.ones(3), "keep": np.ones(2, bool)}})


def test_a_symlog_scale_resolves_small_values_beside_a_wide_range():
    norm = Normalizer({"state": {"min": np.array([-28.0, -1.0]), "max": np.array([28.0, 1.0]), "symlog": 0.5}})
    x = torch.tensor([[-28.0, -1.0], [28.0, 1.0], [0.0, 0.0], [0.01, 0.5]])
    got = norm.normalize("state", x).numpy()
    # by hand: sign(x) ln(1 + |x| / 0.5), then min-max over the ends' images
    np.testing.assert_allclose(got[:3], [[-1, -1], [1, 1], [0, 0]], atol=1e-6)
    np.testing.assert_allclose(got[3], [np.log1p(0.02) / np.log1p(56.0), np.log1p(1.0) / np.log1p(2.0)], rtol=1e-5)
    assert got[3, 0] > 10 * 0.01 / 28.0  # 1 cm near 0 spans over 10x more of the range than it does linearly
    again = Normalizer(norm.stats())
    assert float(again.stats()["state"]["symlog"]) == 0.5
    assert torch.equal(again.normalize("state", x), norm.normalize("state", x))
    with pytest.raises(ValueError, match="never unnormalised"):
        norm.unnormalize("state", x)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="give a positive scale"):
            Normalizer({"state": {"min": np.zeros(1), "max": np.ones(1), "symlog": bad}})


def test_the_state_symlog_trains_into_the_checkpoint_and_is_refused_where_it_cannot_apply(store, tmp_path):
    cfg = make_config("oracle_state", "smoke", val_episodes=1, steps=3, checkpoint_every=3)
    train(override_config(cfg, ["obs.state_symlog=0.5"]), store, tmp_path, progress=False)
    agent = Agent.from_checkpoint(tmp_path / "last.pt")
    assert agent.cfg.obs.state_symlog == 0.5
    assert float(agent.normalizer.stats()["state"]["symlog"]) == 0.5
    assert "symlog" not in agent.normalizer.stats()["proprio"]
    for bad in (-0.5, float("inf"), True):
        with pytest.raises(ConfigError, match="give 0 \\(linear\\) or a positive scale"):
            ObsConfig(lowdim_keys=("state",), obs_mode="state", state_symlog=bad)
    with pytest.raises(ConfigError, match="'state' is not in lowdim_keys"):
        ObsConfig(lowdim_keys=("proprio",), state_symlog=0.5)


def test_the_proprio_parts_are_the_proprio_in_order():
    import gymnasium as gym

    for env_id, names in (("sg_bench/ThrowTrash-v0", ["arm", "gripper", "base_velocity", "base_pose", "legs",
                                                      "manipulating"]),
                          (ENV, ["joint_pos", "joint_vel", "gripper_width", "tcp_pos", "tcp_quat"])):
        env = gym.make(env_id, obs_mode="state")
        obs, _ = env.reset(seed=3)
        obs, *_ = env.step(env.action_space.sample())
        parts = env.unwrapped.proprio_parts()
        env.close()
        assert [n for n, _ in parts] == names and sum(s for _, s in parts) == obs["proprio"].shape[0]
        got = np.concatenate([np.atleast_1d(v) for _, v in env.unwrapped._proprio_parts()]).astype(np.float32)
        np.testing.assert_array_equal(got, obs["proprio"])


def test_a_dropped_proprio_part_cannot_move_the_trained_policy(store, tmp_path):
    cfg = make_config("oracle_state", "smoke", val_episodes=1, steps=3, checkpoint_every=3)
    cfg = override_config(cfg, ['obs.proprio_drop=["joint_vel", "tcp_quat"]'])
    train(cfg, store, tmp_path, progress=False)
    agent = Agent.from_checkpoint(tmp_path / "last.pt")
    assert agent.cfg.obs.proprio_drop == ("joint_vel", "tcp_quat")
    keep = agent.normalizer.stats()["proprio"]["keep"]
    assert keep.tolist() == [True] * 7 + [False] * 7 + [True] * 4 + [False] * 4
    env = make_eval_env(agent.cfg, ENV)
    obs, _ = env.reset(seed=100_001)
    env.close()
    moved = dict(obs, proprio=obs["proprio"] + np.where(keep, 0.0, 3.0).astype(np.float32))
    seen = dict(obs, proprio=obs["proprio"] + np.where(keep, 0.3, 0.0).astype(np.float32))
    acts = []
    for o in (obs, moved, seen):
        agent.reset(seed=5)
        acts.append(agent.select_action(o))
    np.testing.assert_array_equal(acts[0], acts[1])
    assert not np.allclose(acts[0], acts[2])


def test_an_unknown_proprio_part_is_refused_with_the_envs_parts(store):
    cfg = override_config(smoke("oracle_state"), ['obs.proprio_drop=["legs"]'])
    with pytest.raises(ConfigError, match=r"names \['legs'\], not parts of sg_bench/PineappleBowl-v0.*'joint_pos'"):
        TrainingData(store, cfg).stats()
    with pytest.raises(ConfigError, match="'proprio' is not in lowdim_keys"):
        ObsConfig(lowdim_keys=("state",), obs_mode="state", proprio_drop=("legs",))


def test_the_quick_tier_hides_spots_velocity_and_legs_from_the_camera_and_graph_methods(tmp_path):
    from sg_bench.agents.config import config_to_dict
    from sg_bench.agents.presets import with_task
    from sg_bench.bench.grid import Cell
    from sg_bench.bench.learned import agent_config
    from sg_bench.bench.sweep import SweepContext

    spot, franka = "sg_bench/ThrowTrash-v0", ENV
    for method in ("scene_graph", "visible_objects", "rgb", "ptp", "sg_no_3d"):
        cfg = make_config(method, "quick")
        assert with_task(cfg, spot).obs.proprio_drop == ("base_velocity", "legs")
        assert config_to_dict(with_task(cfg, franka)) == config_to_dict(cfg)  # no such part: the recipe as it was
    assert with_task(make_config("oracle_state", "quick"), spot).obs.proprio_drop == ()  # the reference keeps all
    assert with_task(make_config("scene_graph", "smoke"), spot).obs.proprio_drop == ()  # a quick-tier rule
    cell = agent_config(Cell(spot, "scene_graph", "quick"), SweepContext(root=str(tmp_path)))
    assert cell.obs.proprio_drop == ("base_velocity", "legs")


def test_the_quick_tier_gives_the_state_policy_spots_objects_in_its_base_frame(tmp_path):
    from sg_bench.agents.presets import with_task
    from sg_bench.bench.grid import Cell
    from sg_bench.bench.learned import agent_config
    from sg_bench.bench.sweep import SweepContext
    from sg_bench.envs import SPOT_IDS

    for spot in SPOT_IDS:
        assert with_task(make_config("oracle_state", "quick"), spot).obs.state_frame == "body"
        assert with_task(make_config("oracle_state", "smoke"), spot).obs.state_frame == "world"  # a quick-tier rule
        for method in ("scene_graph", "rgb"):  # no state to turn
            assert with_task(make_config(method, "quick"), spot).obs.state_frame == "world"
    assert with_task(make_config("oracle_state", "quick"), ENV).obs.state_frame == "world"  # no mobile base
    ctx = SweepContext(root=str(tmp_path))
    assert agent_config(Cell("sg_bench/HeatUpTea-v0", "oracle_state", "quick"), ctx).obs.state_frame == "body"


def test_a_tier_reads_the_spot_graph_centroids_from_the_base_where_it_says_so(monkeypatch):
    from sg_bench.agents.presets import with_task
    from sg_bench.envs import SPOT_IDS
    from sg_bench.tiers import TIERS

    monkeypatch.setitem(TIERS, "smoke", replace(TIERS["smoke"], mobile_centroid_frame="body",
                                                mobile_centroid_symlog=0.5))
    for spot in SPOT_IDS:
        for method in ("scene_graph", "visible_objects"):
            obs = with_task(make_config(method, "smoke"), spot).obs
            assert (obs.centroid_frame, obs.centroid_symlog, obs.proprio_drop) == ("body", 0.5, ())
        for method in ("sg_no_3d", "sg_no_location", "rgb", "oracle_state"):  # no centroid to turn
            obs = with_task(make_config(method, "smoke"), spot).obs
            assert (obs.centroid_frame, obs.centroid_symlog) == ("world", 0.0)
    obs = with_task(make_config("scene_graph", "smoke"), ENV).obs  # no mobile base
    assert (obs.centroid_frame, obs.centroid_symlog) == ("world", 0.0)
    monkeypatch.undo()
    obs = with_task(make_config("scene_graph", "smoke"), SPOT_IDS[0]).obs
    assert (obs.centroid_frame, obs.centroid_symlog) == ("world", 0.0)


def test_a_body_frame_state_is_the_spot_envs_own_in_training_and_at_test(tmp_path):
    """``obs.state_frame="body"`` on a store collected in the world frame: its training state is what a
    body-frame env gives for the same demo (positions relative to the base, turned by its yaw), and so is its
    evaluation env's; a task without a robot base refuses it, and so does a config that reads no state."""
    import gymnasium as gym

    spot = "sg_bench/ThrowTrash-v0"
    world, body = tmp_path / "world", tmp_path / "body"
    collect(spot, 2, world, obs_mode="state", progress=False)
    collect(spot, 2, body, obs_mode="state", progress=False, env_kwargs={"state_frame": "body"})
    cfg = smoke("oracle_state")
    turned = override_config(cfg, ["obs.state_frame=body"])
    as_world, as_body = TrainingData(world, cfg), TrainingData(world, turned)
    reference = TrainingData(body, cfg)  # the state a body-frame env stored: its own transform
    env = gym.make(spot, obs_mode="state")
    sizes = dict(env.unwrapped.proprio_parts())
    env.close()
    start = sum(size for name, size in sizes.items() if list(sizes).index(name) < list(sizes).index("base_pose"))
    for w, b, ref in zip(as_world.train_eps + as_world.val_eps, as_body.train_eps + as_body.val_eps,
                         reference.train_eps + reference.val_eps, strict=True):
        np.testing.assert_allclose(b["state"], ref["state"], atol=1e-5)
        x, y, yaw = w["proprio"][:, start:start + 3].T
        box = w["state"][:, :2] - np.stack([x, y], 1)
        np.testing.assert_allclose(b["state"][:, 0], np.cos(yaw) * box[:, 0] + np.sin(yaw) * box[:, 1], atol=1e-4)
        np.testing.assert_allclose(b["state"][:, 1], -np.sin(yaw) * box[:, 0] + np.cos(yaw) * box[:, 1], atol=1e-4)
        assert np.abs(b["state"][:, :2] - w["state"][:, :2]).max() > 0.5, "the frames differ"
    env, ref_env = make_eval_env(turned, spot), gym.make(spot, obs_mode="state", state_frame="body")
    np.testing.assert_array_equal(env.reset(seed=7)[0]["state"], ref_env.reset(seed=7)[0]["state"])
    env.close()
    from sg_bench.bench.learned import checkpoint_eval

    train(override_config(turned, ["train.steps=2", "train.checkpoint_every=2"]), world, tmp_path / "run",
          progress=False)
    evaluated = checkpoint_eval(tmp_path / "run" / "last.pt")[1]
    # the frame is what the policy observes, not the task: the rows keep the task's scenario and record the frame
    assert (evaluated.env_kwargs, evaluated.scenario, evaluated.state_frame) == ({}, "default", "body")
    assert evaluated.to_dict()["state_frame"] == "body"
    env = evaluated.make_env()
    np.testing.assert_array_equal(env.reset(seed=7)[0]["state"], ref_env.reset(seed=7)[0]["state"])
    env.close()
    with pytest.raises(ConfigError, match=r"reads its state in the 'body' frame.*not state_frame='world'"):
        checkpoint_eval(tmp_path / "run" / "last.pt", env_kwargs={"state_frame": "world"})
    ref_env.close()
    with pytest.raises(ConfigError, match="has no robot base frame"):
        make_eval_env(turned, ENV)
    with pytest.raises(ConfigError, match="'state' is not in lowdim_keys"):
        override_config(smoke("rgb"), ["obs.state_frame=body"])
    from sg_bench.agents.config import STATE_FRAMES
    from sg_bench.envs.spot.base import STATE_FRAMES as ENV_FRAMES

    assert STATE_FRAMES == ENV_FRAMES, "the config offers the frames the Spot envs take"
