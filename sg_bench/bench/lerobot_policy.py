"""LeRobot policies on the benchmark: the ``pretrained_model`` folder that ``lerobot-train`` writes, behind the
policy contract (`sg_bench.envs.policy`), so ``sg-bench evaluate --policy`` gives it rows beside ours::

    sg-bench evaluate --policy sg_bench.bench.lerobot_policy:lerobot \\
        --policy-kwarg path=OUT/checkpoints/last/pretrained_model --name lerobot_act \\
        --env PineappleBowl-v0 --size 64 --episodes 50 --results outputs/lerobot.jsonl

It runs in a Python that has both lerobot and sg_bench (lerobot pins its own torch and needs Python >= 3.12;
docs/lerobot.md makes that venv, `LEROBOT_VENV`). Only `lerobot` and `LeRobotPolicy` import lerobot and torch;
the rest of this module (folder checks, the observation mapping) is plain numpy, so sg_bench's own venv can
import and test it.

Each step, the env's observation becomes the batch that training saw (the export's feature names,
`sg_bench.data.lerobot`), then lerobot's own pipelines run, as ``lerobot-eval`` runs them::

    obs["proprio"]        (D,) float32            -> observation.state         (1, D) float32
    obs["<cam>_rgb"]      (H, W, 3) uint8         -> observation.images.<cam>  (1, 3, H, W) float32 in [0, 1]
    the env's instruction                         -> task                      [str] (language-conditioned policies)
    -> preprocessor (policy_preprocessor.json: normalisation with the training statistics, device)
    -> policy.select_action -> postprocessor (unnormalise, to the CPU) -> (A,) float32 action

Depth and segmentation are not exported, so no LeRobot policy trained on the export reads them.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sg_bench.envs.policy import ObservationSpec, PolicyError, PolicySpec
from sg_bench.errors import ConfigError

LEROBOT_VENV = "/work/venv-lerobot"
"""Where docs/lerobot.md puts the venv in which lerobot and sg_bench meet (Python 3.12)."""
DEFAULT_IMAGE_SIZE = 64
"""The camera size the factory declares (the size the LeRobot benchmark trains at); a model trained at another
size is refused with the ``--size`` to give."""
CONFIG_FILE = "config.json"
WEIGHTS_FILES = ("model.safetensors", "model.safetensors.index.json")
STATE_FEATURE = "observation.state"
IMAGE_PREFIX = "observation.images."
STATE_KEY = "proprio"
RGB_SUFFIX = "_rgb"


@dataclass(frozen=True)
class ObsInput:
    """One input feature of a LeRobot policy and the env observation it is read from."""

    feature: str
    """The LeRobot feature name (``observation.state``, ``observation.images.<cam>``)."""
    obs_key: str
    """The sg_bench observation key (``proprio``, ``<cam>_rgb``)."""
    shape: tuple[int, ...]
    """The observation's shape in the env: ``(D,)`` for the state, ``(H, W, 3)`` for a camera."""

    @property
    def is_image(self) -> bool:
        return self.feature.startswith(IMAGE_PREFIX)


def observation_inputs(features: Mapping[str, Mapping[str, Any]]) -> tuple[ObsInput, ...]:
    """The env observations behind `features`: a policy config's ``input_features`` (``type`` VISUAL / STATE,
    images ``[3, H, W]``) or an export's ``meta/info.json`` ``features`` (``dtype`` video / image, images
    ``[H, W, 3]``; its non-observation columns are skipped). A feature the env has no observation for is a
    `ConfigError` that lists them."""
    inputs, unknown = [], []
    for name, ft in features.items():
        if not name.startswith("observation."):
            if "type" in ft:  # a policy's input that is no observation (a config edited by hand)
                unknown.append(name)
            continue
        shape = tuple(int(s) for s in ft.get("shape", ()))
        if name == STATE_FEATURE:
            if len(shape) != 1:
                raise ConfigError(f"feature {name!r} has shape {list(shape)}; sg_bench's proprio is a vector")
            inputs.append(ObsInput(name, STATE_KEY, shape))
        elif name.startswith(IMAGE_PREFIX) and "." not in name[len(IMAGE_PREFIX):]:
            if len(shape) != 3 or 3 not in (shape[0], shape[-1]):
                raise ConfigError(f"feature {name!r} has shape {list(shape)}; an RGB camera is [3, H, W] or "
                                  "[H, W, 3]")
            names = ft.get("names") or [None]
            chw = ft.get("type") == "VISUAL" or names[0] in ("channels", "channel")  # a config's images are CHW
            h, w = shape[1:] if chw else shape[:2]
            inputs.append(ObsInput(name, name[len(IMAGE_PREFIX):] + RGB_SUFFIX, (h, w, 3)))
        else:
            unknown.append(name)
    if unknown:
        raise ConfigError(f"the policy reads {unknown}, which no sg_bench env provides; it can read "
                          f"{STATE_FEATURE!r} (proprio) and '{IMAGE_PREFIX}<camera>' (the camera's rgb): train it "
                          "on an `sg-bench export-lerobot` dataset")
    if not inputs:
        raise ConfigError("the policy reads no observation.state and no camera; train it on an `sg-bench "
                          "export-lerobot` dataset")
    return tuple(inputs)


def image_size(inputs: tuple[ObsInput, ...]) -> int | None:
    """The one square camera size of `inputs` (None: the policy reads no camera)."""
    sizes = {i.shape[:2] for i in inputs if i.is_image}
    if not sizes:
        return None
    if len(sizes) > 1 or any(h != w for h, w in sizes):
        raise ConfigError(f"the policy's cameras are {sorted(sizes)} (H, W); sg_bench renders every camera square "
                          "at one size: train on an export of a store collected at one --size")
    return next(iter(sizes))[0]


def check_inputs(inputs: tuple[ObsInput, ...], observation_space) -> None:
    """A `ConfigError` unless the env's Dict observation space has every input, at the policy's shape; the
    message names what differs and the flag that fixes it."""
    spaces = getattr(observation_space, "spaces", None)
    if spaces is None:
        raise ConfigError(f"the env's observation space is {observation_space}, not a Dict; a LeRobot policy reads "
                          "the rgbd observations: evaluate with --obs-mode rgbd")
    missing = [i for i in inputs if i.obs_key not in spaces]
    if missing:
        cams = sorted(k[:-len(RGB_SUFFIX)] for k in spaces if k.endswith(RGB_SUFFIX))
        raise ConfigError(f"the policy reads {[i.feature for i in missing]}, the env has no "
                          f"{[i.obs_key for i in missing]} (its observations: {sorted(spaces)}; cameras {cams}): "
                          "evaluate it on the task it was trained on, with --obs-mode rgbd")
    for i in inputs:
        have = tuple(spaces[i.obs_key].shape)
        if have != i.shape:
            fix = f"evaluate with --size {i.shape[0]}" if i.is_image else "evaluate it on the task it was trained on"
            raise ConfigError(f"the policy reads {i.feature} of shape {list(i.shape)}, the env gives {i.obs_key} "
                              f"of shape {list(have)}: {fix}")


def to_batch(obs: Mapping[str, np.ndarray], inputs: tuple[ObsInput, ...]) -> dict[str, np.ndarray]:
    """The policy's inputs from one env observation, as training saw them, with a batch axis of 1: the state
    ``(1, D)`` float32, each camera ``(1, 3, H, W)`` float32 in [0, 1] (from ``(H, W, 3)`` uint8)."""
    batch = {}
    for i in inputs:
        x = np.asarray(obs[i.obs_key])
        if x.shape != i.shape:
            raise ConfigError(f"observation {i.obs_key} has shape {list(x.shape)}, the policy reads {list(i.shape)}")
        if i.is_image:
            if x.dtype != np.uint8:
                raise ConfigError(f"observation {i.obs_key} is {x.dtype}; a camera's rgb is uint8")
            batch[i.feature] = np.ascontiguousarray(x.transpose(2, 0, 1)[None], dtype=np.float32) / np.float32(255)
        else:
            batch[i.feature] = x.astype(np.float32)[None]
    return batch


def read_config(path: str | Path) -> dict[str, Any]:
    """The ``config.json`` of the LeRobot pretrained-policy folder at `path`, checked: a `ConfigError` that
    points at the ``pretrained_model`` folder when `path` is not one."""
    path = Path(path)
    hint = ("give the pretrained_model folder that lerobot-train writes: OUTPUT_DIR/checkpoints/last/"
            "pretrained_model (or checkpoints/<step>/pretrained_model)")
    if not path.is_dir():
        raise ConfigError(f"path={str(path)!r}: no such folder; {hint}")
    for inner in ("pretrained_model", "last/pretrained_model", "checkpoints/last/pretrained_model"):
        if not (path / CONFIG_FILE).exists() and (path / inner / CONFIG_FILE).exists():
            raise ConfigError(f"path={str(path)!r} is a lerobot-train output, not its policy: give "
                              f"path={path / inner}")
    if not (path / CONFIG_FILE).is_file() or not any((path / f).is_file() for f in WEIGHTS_FILES):
        have = sorted(p.name for p in path.iterdir())[:12]
        raise ConfigError(f"path={str(path)!r} is not a LeRobot policy folder (it needs {CONFIG_FILE} and "
                          f"{WEIGHTS_FILES[0]}; it has {have}); {hint}")
    try:
        config = json.loads((path / CONFIG_FILE).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{path / CONFIG_FILE} does not read as JSON ({exc}); {hint}") from exc
    if not isinstance(config, dict) or "type" not in config or "input_features" not in config:
        raise ConfigError(f"{path / CONFIG_FILE} is not a LeRobot policy config (no 'type' and 'input_features'); "
                          f"{hint}")
    return config


def observation_of(path: str | Path) -> ObservationSpec:
    """What the policy at `path` observes: the rgbd cameras at the size it was trained on."""
    size = image_size(observation_inputs(read_config(path)["input_features"]))
    return ObservationSpec(obs_mode="rgbd", image_size=size or DEFAULT_IMAGE_SIZE)


def _import_lerobot():
    try:
        import lerobot
        import torch
    except ImportError as exc:
        raise ConfigError(f"lerobot is not importable in this Python ({sys.executable}: {exc}); evaluate LeRobot "
                          f"policies in the venv where lerobot and sg_bench meet: {LEROBOT_VENV}/bin/python -m "
                          "sg_bench.cli evaluate ... (docs/lerobot.md makes it)") from exc
    return lerobot, torch


class LeRobotPolicy:
    """A loaded LeRobot policy and its pre/post-processor pipelines behind the contract (``reset``, ``act``).

    `inputs` say which observations it reads; `action_shape` is the env's. ``reset(seed)`` clears the policy's
    observation and action queues (and the pipelines' per-episode state) and seeds torch's global generator,
    the one lerobot's samplers draw from (Diffusion's noise), so an episode's actions follow from its seed."""

    def __init__(self, policy, preprocessor, postprocessor, inputs: tuple[ObsInput, ...],
                 action_shape: tuple[int, ...], instruction: str | None = None):
        _, self._torch = _import_lerobot()
        self.policy, self.preprocessor, self.postprocessor = policy, preprocessor, postprocessor
        self.inputs, self.action_shape, self.instruction = inputs, tuple(action_shape), instruction

    def reset(self, seed: int | None = None) -> None:
        self.policy.reset()
        for pipeline in (self.preprocessor, self.postprocessor):
            pipeline.reset()
        if seed is not None:
            self._torch.manual_seed(int(seed))

    def act(self, obs, info) -> np.ndarray:
        torch = self._torch
        batch: dict[str, Any] = {k: torch.from_numpy(v) for k, v in to_batch(obs, self.inputs).items()}
        if self.instruction is not None:
            batch["task"] = [self.instruction]
        with torch.inference_mode():
            out = self.policy.select_action(self.preprocessor(batch))
            action = out if isinstance(out, torch.Tensor) else out["action"]  # a PolicyOutput carries it
            action = self.postprocessor(action)
        action = action.detach().to("cpu", torch.float32).numpy()
        if action.shape != (1, *self.action_shape):
            raise PolicyError(f"the LeRobot policy returned actions of shape {list(action.shape)}, the env takes "
                              f"(1, {', '.join(map(str, self.action_shape))}) per step")
        return action[0]


def lerobot(spec: PolicySpec, path: str, device: str = "cpu", threads: int = 1) -> LeRobotPolicy:
    """Factory: the LeRobot policy in the folder `path` (``OUTPUT_DIR/checkpoints/last/pretrained_model``, as
    lerobot-train writes it: config.json, model.safetensors, policy_preprocessor.json, ...), on `device`, with
    `threads` torch threads (1, as sg_bench's own checkpoints evaluate: one step's small convolutions gain
    nothing from more, and lose much when the cores are shared).

    Refused before any episode: a folder that is not a LeRobot policy, inputs the env does not provide (another
    task's cameras, another camera size: the message gives ``--size``), or an action size other than the env's."""
    config = read_config(path)
    inputs = observation_inputs(config["input_features"])
    check_inputs(inputs, spec.observation_space)
    action_shape = tuple(getattr(spec.action_space, "shape", None) or ())
    trained = tuple(config.get("output_features", {}).get("action", {}).get("shape", ()))
    if trained != action_shape:
        raise ConfigError(f"the policy at {path} outputs actions of shape {list(trained)}, {spec.env_id} takes "
                          f"{list(action_shape)}: evaluate it on the task it was trained on")
    if not isinstance(threads, int) or threads < 1:
        raise ConfigError(f"threads={threads!r}: give a whole number of torch threads, 1 or more")
    _, torch = _import_lerobot()
    torch.set_num_threads(threads)
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    cfg = PreTrainedConfig.from_pretrained(path)
    cfg.device, cfg.pretrained_path = device, Path(path)
    try:
        policy_cls = get_policy_class(cfg.type)
    except (ValueError, ImportError) as exc:
        raise ConfigError(f"the policy at {path} is of type {cfg.type!r}, which this lerobot cannot build ({exc}); "
                          f"install the extra it needs (most are named by type: pip install 'lerobot[{cfg.type}]')"
                          ) from exc
    policy = policy_cls.from_pretrained(path, config=cfg)
    preprocessor, postprocessor = make_pre_post_processors(
        cfg, pretrained_path=path, preprocessor_overrides={"device_processor": {"device": device}})
    return LeRobotPolicy(policy, preprocessor, postprocessor, inputs, action_shape, spec.instruction)


lerobot.observation = ObservationSpec(obs_mode="rgbd", image_size=DEFAULT_IMAGE_SIZE)


__all__ = ["LEROBOT_VENV", "LeRobotPolicy", "ObsInput", "check_inputs", "image_size", "lerobot", "observation_inputs",
           "observation_of", "read_config", "to_batch"]
