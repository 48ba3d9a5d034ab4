"""The one diffusion agent: an observation encoder and a denoiser over action chunks (Diffusion Policy, PTP).

Training (`forward`) is DDPM: noise the normalised action window at a random step of the ``squaredcos_cap_v2``
schedule and regress the noise (or the clean window, ``prediction_type="sample"``). Sampling is DDIM from the same
config. At test `select_action` queues the last ``n_obs_steps`` observations, predicts a window and executes
``n_action_steps`` of it, starting at the current step. PTP's window also holds the ``n_past_actions`` executed
before the current step; it samples ``n_candidates`` windows and runs the one whose predicted past is closest to
the actions actually executed (`select_candidate`). `with_inference` changes only how a trained agent samples and
executes (``n_action_steps``, ``num_inference_steps``), for evaluating one checkpoint several ways.
"""

from __future__ import annotations

from collections import deque

import numpy as np
import torch
import torch.nn.functional as F
from diffusers import DDIMScheduler, DDPMScheduler
from diffusers.training_utils import EMAModel
from torch import nn

from sg_bench.agents.checkpoint import CheckpointError, config_of, read_checkpoint
from sg_bench.agents.config import AgentConfig, override_config
from sg_bench.agents.diffusion.normalizer import Normalizer
from sg_bench.agents.diffusion.transformer import TransformerDenoiser
from sg_bench.agents.diffusion.unet import ConditionalUnet1D
from sg_bench.agents.encoders import build_encoder, image_keys
from sg_bench.agents.encoders.appearance import APPEARANCE_KEYS
from sg_bench.agents.encoders.scene_graph import graph_keys
from sg_bench.agents.frames import BASE_POSE_AT, centroids_in_base_frame
from sg_bench.errors import ConfigError

FROZEN_FEATURES = "frozen_features"


INFERENCE_FIELDS = ("diffusion.n_action_steps", "diffusion.num_inference_steps")
"""Config fields that change sampling and execution only, not the trained weights (`DiffusionAgent.with_inference`)."""


def make_schedulers(cfg: AgentConfig) -> tuple[DDPMScheduler, DDIMScheduler]:
    """DDPM for training and DDIM (from the DDPM config, so the same noise levels) for sampling."""
    d = cfg.diffusion
    ddpm = DDPMScheduler(num_train_timesteps=d.num_train_timesteps, beta_schedule="squaredcos_cap_v2",
                         clip_sample=d.clip_sample, prediction_type=d.prediction_type)
    ddim = DDIMScheduler.from_config(ddpm.config)
    ddim.set_timesteps(d.num_inference_steps)
    return ddpm, ddim


def observation_keys(cfg: AgentConfig, shapes: dict[str, tuple[int, ...]]) -> tuple[str, ...]:
    """Every observation key the agent reads."""
    keys = list(cfg.obs.lowdim_keys)
    if cfg.encoder.kind == "rgb":
        keys += image_keys(cfg, shapes)
    elif cfg.encoder.kind == "scene_graph":
        keys += graph_keys(cfg.obs.graph)
    return tuple(keys)


def select_candidate(past_pred: torch.Tensor, executed: torch.Tensor, n_executed: int) -> int:
    """PTP's test-time rule: the candidate whose predicted past matches the executed actions best.

    past_pred (K, P, A) normalised past actions of K samples; executed (P, A) the executed past (normalised, the
    oldest first); only the last `n_executed` steps are compared (none at an episode's start: candidate 0).
    """
    if n_executed <= 0:
        return 0
    n = min(n_executed, past_pred.shape[1])
    err = ((past_pred[:, -n:] - executed[-n:][None]) ** 2).mean(dim=(1, 2))
    return int(err.argmin())


def make_ema(agent: nn.Module) -> EMAModel:
    """Diffusion Policy's EMA: warm-up ``1 - (1 + step) ** -power`` capped at ``ema_max_decay``."""
    t = agent.cfg.train
    return EMAModel(agent.parameters(), decay=t.ema_max_decay, use_ema_warmup=True, power=t.ema_power, inv_gamma=1.0)


class DiffusionAgent(nn.Module):
    """Args:
        cfg: the resolved `AgentConfig`.
        stats: normalisation statistics ``{key: {"min", "max"}}`` for ``action`` and every normalised obs key.
        shapes: per-step shape of every observation key and ``action`` (no batch or time axis).
    """

    def __init__(self, cfg: AgentConfig, stats: dict, shapes: dict[str, tuple[int, ...]]):
        super().__init__()
        self.cfg, self.shapes = cfg, {k: tuple(v) for k, v in shapes.items()}
        self.obs_keys = observation_keys(cfg, self.shapes)
        missing = [k for k in (*self.obs_keys, "action") if k not in self.shapes]
        if missing:
            raise KeyError(f"{cfg.method}: the data has no {missing}; it has {sorted(self.shapes)}")
        graph = ("sg_node_centroid",) if cfg.encoder.kind == "scene_graph" else ()
        self.norm_keys = tuple(cfg.obs.lowdim_keys) + graph
        need = [k for k in ("action", *self.norm_keys) if k not in stats]
        if need:
            raise KeyError(f"{cfg.method}: normalisation statistics missing for {need}; compute them over the training "
                           "data (TrainingData.stats)")
        self.base_pose_at = None
        if cfg.obs.centroid_frame == "body":
            at = stats.get("sg_node_centroid", {}).get(BASE_POSE_AT)
            if at is None:
                raise KeyError(f"{cfg.method}: obs.centroid_frame='body' needs the base pose's place in proprio "
                               f"(stats['sg_node_centroid'][{BASE_POSE_AT!r}], from TrainingData.stats)")
            self.base_pose_at = int(np.asarray(at))
        self.normalizer = Normalizer({k: {s: v for s, v in stats[k].items() if s != BASE_POSE_AT}
                                      for k in ("action", *self.norm_keys)})
        self.encoder = build_encoder(cfg, self.shapes)
        if cfg.encoder.frozen_from:
            self.encoder.requires_grad_(False)
        d = cfg.diffusion
        self.action_dim = self.shapes["action"][0]
        if d.backbone == "unet":
            self.denoiser = ConditionalUnet1D(self.action_dim, self.encoder.out_dim * d.n_obs_steps, d.down_dims,
                                              d.kernel_size, d.n_groups, d.step_embed_dim)
        else:
            self.denoiser = TransformerDenoiser(self.action_dim, self.encoder.out_dim, d.window, d.n_obs_steps,
                                                d.t_width, d.t_layers, d.t_heads)
        self.noise_scheduler, self.sampler = make_schedulers(cfg)
        self.generator: torch.Generator | None = None
        self.reset()

    @classmethod
    def from_checkpoint(cls, path, *, use_ema: bool = True, env_id: str | None = None,
                        config: AgentConfig | None = None) -> DiffusionAgent:
        """The agent a checkpoint holds, in eval mode, with its EMA weights unless ``use_ema=False``.

        `env_id` / `config`, when given, must be what it was trained with (else `CheckpointError` says why).
        """
        payload = read_checkpoint(path, env_id=env_id, config=config)
        agent = cls(config_of(payload), payload["stats"], payload["shapes"])
        agent.load_state_dict(payload["model"])
        if use_ema and payload.get("weights") != "ema":
            if payload.get("ema") is None:
                raise CheckpointError(f"{path} holds no EMA weights; load it with use_ema=False")
            ema = make_ema(agent)
            ema.load_state_dict(payload["ema"])
            ema.copy_to(agent.parameters())
        agent.dataset = payload["dataset"]
        agent.checkpoint_step = payload.get("step")
        agent.checkpoint_cpu_s = payload.get("cpu_s")
        return agent.eval()

    def with_inference(self, items: list[str] | tuple[str, ...]) -> DiffusionAgent:
        """This agent with inference-time fields overridden (``diffusion.n_action_steps=15``: the same weights,
        executing more of each predicted window; ``diffusion.num_inference_steps``); its `cfg` records them. Any
        other field changes what was trained and is a `ConfigError`."""
        bad = [i for i in items if i.partition("=")[0] not in INFERENCE_FIELDS]
        if bad:
            raise ConfigError(f"{bad}: only the inference-time fields {list(INFERENCE_FIELDS)} can change at "
                              "evaluation; the others need training again (sg-bench train --set)")
        self.cfg = override_config(self.cfg, items)
        self.noise_scheduler, self.sampler = make_schedulers(self.cfg)
        self.reset()
        return self

    # ------------------------------------------------------------------ core
    def encode(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """obs {key: (B, To, ...)} in data units -> conditioning: (B, To * F) for the U-Net, (B, To, F) tokens.

        With a frozen encoder, ``obs[FROZEN_FEATURES]`` (B, To, F), the encoder's cached per-step output
        (`frozen_features`), stands in for the observations it was computed from.
        """
        if self.cfg.encoder.frozen_from and FROZEN_FEATURES in obs:
            feat = obs[FROZEN_FEATURES].float()
        elif self.cfg.encoder.frozen_from:
            with torch.no_grad():
                feat = self.encoder(self._normalized(obs))
        else:
            feat = self.encoder(self._normalized(obs))
        return feat.flatten(1) if self.cfg.diffusion.backbone == "unet" else feat

    def stats(self) -> dict[str, dict[str, np.ndarray]]:
        """The statistics this agent was built from (for checkpoints): the normaliser's, and where the base pose
        sits in ``proprio`` when the centroids are read in the base frame."""
        out = self.normalizer.stats()
        if self.base_pose_at is not None:
            out["sg_node_centroid"][BASE_POSE_AT] = np.int64(self.base_pose_at)
        return out

    def _normalized(self, obs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        if self.base_pose_at is not None and "sg_node_centroid" in obs:
            obs = dict(obs, sg_node_centroid=centroids_in_base_frame(obs["sg_node_centroid"], obs["sg_node_mask"],
                                                                      obs["proprio"], self.base_pose_at))
        return {k: (self.normalizer.normalize(k, v.float()) if k in self.norm_keys else v) for k, v in obs.items()
                if k in self.obs_keys or k in APPEARANCE_KEYS}

    @torch.no_grad()
    def frozen_features(self, steps: dict[str, np.ndarray], chunk: int = 64) -> np.ndarray:
        """A frozen encoder's output for every step of an episode: {key: (T, ...)} -> (T, F), as at test time
        (eval mode: centre crops). PTP trains its head on these, computed once (Torne et al.: cached embeddings)."""
        if not self.cfg.encoder.frozen_from:
            raise ValueError(f"{self.cfg.method}: the encoder trains end to end; only a frozen one has cached features")
        was = self.encoder.training
        self.encoder.eval()
        n = len(next(iter(steps.values())))
        out = []
        for i in range(0, n, chunk):
            obs = {k: torch.as_tensor(v[i:i + chunk])[:, None] for k, v in steps.items() if k in self.obs_keys}
            out.append(self.encoder(self._normalized(obs))[:, 0])
        self.encoder.train(was)
        return torch.cat(out).numpy()

    def _chunk(self, cond: torch.Tensor) -> torch.Tensor:
        """The chunk head: the backbone's output from a zero window at step 0, (B, W, A) normalised."""
        zeros = torch.zeros((cond.shape[0], self.cfg.diffusion.window, self.action_dim))
        return self.denoiser(zeros, torch.zeros(cond.shape[0], dtype=torch.long), cond)

    def forward(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        """batch: observations (B, To, ...) and ``action`` (B, W, A) in data units -> (loss, logs)."""
        chunk = self.cfg.diffusion.head == "chunk"
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.cfg.train.bf16):  # matmuls and convolutions
            cond = self.encode(batch)
            actions = self.normalizer.normalize("action", batch["action"].float())
            if chunk:
                pred = self._chunk(cond)
            else:
                b = actions.shape[0]
                noise = torch.randn(actions.shape, generator=self.generator)
                steps = torch.randint(0, self.noise_scheduler.config.num_train_timesteps, (b,),
                                      generator=self.generator)
                noisy = self.noise_scheduler.add_noise(actions, noise, steps)
                pred = self.denoiser(noisy, steps, cond)
        if chunk:
            return self._loss_logs(F.l1_loss(pred.float(), actions, reduction="none"))
        target = noise if self.cfg.diffusion.prediction_type == "epsilon" else actions
        return self._loss_logs(F.mse_loss(pred.float(), target, reduction="none"))

    def _loss_logs(self, err: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
        """The mean of the per-element error (B, W, A) and its logs (PTP: past and future parts apart)."""
        loss = err.mean()
        logs = {"loss": float(loss.detach())}
        p = self.cfg.diffusion.n_past_actions
        if p:
            logs["loss_past"] = float(err[:, :p].mean().detach())
            logs["loss_future"] = float(err[:, p:].mean().detach())
        return loss, logs

    @torch.no_grad()
    def sample_window(self, obs: dict[str, torch.Tensor], n_samples: int = 1) -> torch.Tensor:
        """obs {key: (B, To, ...)} -> normalised action windows (B, n_samples, W, A) by DDIM (the chunk head: its
        one deterministic window, repeated)."""
        cond = self.encode(obs)
        b = cond.shape[0]
        if self.cfg.diffusion.head == "chunk":
            return self._chunk(cond)[:, None].expand(b, n_samples, -1, -1)
        cond = cond.repeat_interleave(n_samples, dim=0)
        d = self.cfg.diffusion
        x = torch.randn((b * n_samples, d.window, self.action_dim), generator=self.generator)
        for t in self.sampler.timesteps:
            steps = torch.full((x.shape[0],), int(t), dtype=torch.long)
            out = self.denoiser(x, steps, cond)
            x = self.sampler.step(out, t, x, generator=self.generator).prev_sample
        return x.view(b, n_samples, d.window, self.action_dim)

    @torch.no_grad()
    def predict_action_chunk(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """obs {key: (B, To, ...)} -> the actions to execute (B, Ta, A) in data units (first candidate for PTP)."""
        d = self.cfg.diffusion
        window = self.sample_window(obs)[:, 0]
        return self.normalizer.unnormalize("action", window[:, d.exec_offset:d.exec_offset + d.n_action_steps])

    # --------------------------------------------------------------- acting
    def reset(self, seed: int | None = None) -> None:
        """Start an episode: empty queues; `seed` reseeds the sampling noise (same seed, same actions)."""
        d = self.cfg.diffusion
        self._obs = deque(maxlen=d.n_obs_steps)
        self._actions: deque = deque()
        self._executed = deque(maxlen=max(d.n_past_actions, 1))
        self._ensemble: deque = deque()  # (step the window starts at, its future part (F, A) normalised)
        self._t = 0
        if seed is not None:
            self.generator = torch.Generator().manual_seed(int(seed))

    def _to_tensor(self, obs: dict) -> dict[str, torch.Tensor]:
        missing = [k for k in self.obs_keys if k not in obs]
        if missing:
            raise KeyError(f"{self.cfg.method} needs observation keys {missing}; got {sorted(obs)}. Build the env "
                           "with `make_eval_env(agent.cfg, env_id)`")
        return {k: torch.as_tensor(np.asarray(obs[k])) for k in self.obs_keys}

    def act(self, obs: dict, info: dict | None = None) -> np.ndarray:
        """The policy contract's step (`sg_bench.envs.policy`): `select_action` of `obs`."""
        return self.select_action(obs)

    @torch.no_grad()
    def select_action(self, obs: dict) -> np.ndarray:
        """One env observation (no batch axis) -> the action (A,) to run now."""
        d = self.cfg.diffusion
        step = self._to_tensor(obs)
        if not self._obs:
            self._obs.extend([step] * d.n_obs_steps)  # the first observation repeated, as training pads
        else:
            self._obs.append(step)
        if d.ensemble_decay >= 0:
            return self._ensembled_action()
        if not self._actions:
            batch = {k: torch.stack([o[k] for o in self._obs])[None] for k in self.obs_keys}
            k = d.n_candidates
            windows = self.sample_window(batch, k)[0]  # (K, W, A)
            pick = 0
            if d.n_past_actions:
                past = torch.zeros(d.n_past_actions, self.action_dim)
                done = list(self._executed)
                if done:
                    past[-len(done):] = self.normalizer.normalize("action", torch.stack(done))
                pick = select_candidate(windows[:, :d.n_past_actions], past, len(done))
            chunk = self.normalizer.unnormalize("action", windows[pick, d.exec_offset:d.exec_offset + d.n_action_steps])
            self._actions.extend(chunk)
        action = self._actions.popleft()
        self._executed.append(action)
        return action.numpy().astype(np.float32)

    def _ensembled_action(self) -> np.ndarray:
        """ACT's temporal ensembling: a window every step; this step's action is the average of every live
        window's prediction for it, weighted ``exp(-ensemble_decay * i)`` with i = 0 for the oldest window."""
        d = self.cfg.diffusion
        batch = {k: torch.stack([o[k] for o in self._obs])[None] for k in self.obs_keys}
        window = self.sample_window(batch, 1)[0, 0]
        self._ensemble.append((self._t, window[d.exec_offset:]))
        while self._ensemble and self._t - self._ensemble[0][0] >= len(self._ensemble[0][1]):
            self._ensemble.popleft()  # a window whose last step has passed
        preds = torch.stack([chunk[self._t - start] for start, chunk in self._ensemble])
        weights = torch.exp(-d.ensemble_decay * torch.arange(len(preds), dtype=torch.float32))
        action = self.normalizer.unnormalize("action", (weights[:, None] * preds).sum(0) / weights.sum())
        self._t += 1
        self._executed.append(action)
        return action.numpy().astype(np.float32)
