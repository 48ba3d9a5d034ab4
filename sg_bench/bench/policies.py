"""Users' policies on the benchmark: ``sg-bench evaluate --policy MODULE:FACTORY`` and the adapters that put other
libraries' models behind the policy contract (`sg_bench.envs.policy`).

A factory is a callable ``factory(spec: PolicySpec, **kwargs) -> Policy``. It may declare what its policy observes
with an ``observation`` attribute (an `ObservationSpec`; default: the cameras at 128 px, no scene graph).
`SubmittedFactory` loads it (from a module path or a ``.py`` file), records where it came from (the file's
SHA-256, or the package's version) and wraps its policy so that an exception inside ``reset`` or ``act`` becomes a
`PolicyError` that names the episode and the step. The rows of a submitted policy carry ``policy.submitted``.

`sb3` is a factory for Stable-Baselines3 models (``model.predict`` on our Dict observations).
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.metadata
import importlib.util
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym

from sg_bench.envs.policy import ObservationSpec, PolicyError, PolicySpec, check_policy
from sg_bench.errors import ConfigError


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16]


def load_factory(source: str) -> tuple[Any, dict[str, Any]]:
    """The factory named by ``MODULE:NAME`` or ``path/to/file.py:NAME``, and its provenance (``source`` and the
    file's ``sha256`` or the package's ``version``). Every failure is a `ConfigError` that says what to fix."""
    where, sep, name = source.rpartition(":")
    if not sep or not where or not name:
        raise ConfigError(f"--policy {source!r}: give MODULE:FACTORY (e.g. my_pkg.policies:make_policy) or "
                          "path/to/file.py:FACTORY")
    provenance: dict[str, Any] = {"source": source}
    try:
        if where.endswith(".py"):
            path = Path(where)
            if not path.is_file():
                raise ConfigError(f"--policy {source!r}: no file {where}")
            spec = importlib.util.spec_from_file_location(f"sg_bench_submitted_{path.stem}", path)
            module = importlib.util.module_from_spec(spec)
            sys.modules[spec.name] = module  # so that its classes pickle for evaluation workers
            spec.loader.exec_module(module)
            provenance["sha256"] = _sha256(path)
        else:
            module = importlib.import_module(where)
            try:
                provenance["version"] = importlib.metadata.version(where.split(".")[0])
            except importlib.metadata.PackageNotFoundError:
                file = getattr(module, "__file__", None)
                provenance["sha256"] = _sha256(Path(file)) if file else None
    except ConfigError:
        raise
    except Exception as exc:  # noqa: BLE001 - whatever the user's module raises on import
        raise ConfigError(f"--policy {source!r}: {where} does not import ({type(exc).__name__}: {exc})") from exc
    factory = getattr(module, name, None)
    if not callable(factory):
        names = sorted(k for k, v in vars(module).items() if callable(v) and not k.startswith("_"))
        raise ConfigError(f"--policy {source!r}: {where} has no callable {name!r}; it has {names}")
    observation = getattr(factory, "observation", ObservationSpec())
    if not isinstance(observation, ObservationSpec):
        raise ConfigError(f"--policy {source!r}: {name}.observation must be an sg_bench.envs.policy.ObservationSpec, "
                          f"not {type(observation).__name__}")
    return factory, provenance


def policy_spec(env: gym.Env, observation: ObservationSpec, env_kwargs: dict[str, Any] | None = None) -> PolicySpec:
    """What a factory is told about `env`, the env stack its policy acts in (made with `env_kwargs`)."""
    spec = env.spec
    return PolicySpec(env_id=spec.id if spec else type(env.unwrapped).__name__, env_kwargs=dict(env_kwargs or {}),
                      observation_space=env.observation_space, action_space=env.action_space,
                      max_episode_steps=spec.max_episode_steps if spec else None,
                      instruction=getattr(env.unwrapped, "instruction", None), observation=observation)


class SubmittedPolicy:
    """A user's policy behind the contract: an exception in its ``reset`` or ``act`` is a `PolicyError` naming the
    episode (seed) and the step, so that evaluation can stop with that message or record the episode as failed."""

    def __init__(self, inner, name: str):
        self.inner, self.name = check_policy(inner, f"the policy from {name}"), name
        self.seed, self.t = None, 0

    def reset(self, seed: int | None = None) -> None:
        self.seed, self.t = seed, 0
        try:
            self.inner.reset(seed=seed)
        except Exception as exc:  # noqa: BLE001 - the user's code
            raise PolicyError(f"episode seed {seed}: {self.name}'s reset raised {type(exc).__name__}: {exc}") from exc

    def act(self, obs, info):
        try:
            action = self.inner.act(obs, info)
        except Exception as exc:  # noqa: BLE001 - the user's code
            raise PolicyError(f"episode seed {self.seed}, step {self.t}: {self.name}'s act raised "
                              f"{type(exc).__name__}: {exc}") from exc
        self.t += 1
        return action


class SubmittedFactory:
    """``env -> SubmittedPolicy``: loads the factory at `source` (again in each evaluation worker) and calls it with
    the env's `PolicySpec` and `kwargs`. Pickles, so evaluation can run on several processes."""

    def __init__(self, source: str, kwargs: dict[str, Any] | None = None, env_kwargs: dict[str, Any] | None = None,
                 observation: ObservationSpec | None = None):
        self.source, self.kwargs, self.env_kwargs = source, dict(kwargs or {}), dict(env_kwargs or {})
        factory, self.provenance = load_factory(source)
        self.observation = observation or getattr(factory, "observation", ObservationSpec())

    def __call__(self, env: gym.Env) -> SubmittedPolicy:
        factory, _ = load_factory(self.source)
        try:
            policy = factory(policy_spec(env, self.observation, self.env_kwargs), **self.kwargs)
        except TypeError as exc:
            raise ConfigError(f"--policy {self.source}: the factory does not take the spec and the kwargs "
                              f"{sorted(self.kwargs)} ({exc}); a factory is factory(spec, **kwargs)") from exc
        return SubmittedPolicy(policy, self.source)

    def record(self) -> dict[str, Any]:
        """What the rows record of the policy: its source, hash or version, kwargs and observation."""
        obs = self.observation
        return {"submitted": True, **self.provenance, "kwargs": self.kwargs,
                "observation": {"obs_mode": obs.obs_mode, "image_size": obs.image_size,
                                "scene_graph": dict(obs.scene_graph) if obs.scene_graph is not None else None}}


# --------------------------------------------------------------------------------------------- adapters
class SB3Policy:
    """A Stable-Baselines3 model behind the contract: ``act`` is ``model.predict(obs, deterministic)``."""

    def __init__(self, model, deterministic: bool = True):
        self.model, self.deterministic = model, deterministic

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self.model.set_random_seed(int(seed))

    def act(self, obs, info):
        action, _ = self.model.predict(obs, deterministic=self.deterministic)
        return action


def sb3(spec: PolicySpec, path: str, algo: str = "PPO", deterministic: bool = True) -> SB3Policy:
    """Factory: the SB3 model saved at `path` (``model.save``), of algorithm `algo` (PPO, SAC, TD3, A2C, DDPG, DQN).

        sg-bench evaluate --policy sg_bench.bench.policies:sb3 --policy-kwarg path=model.zip --name my_ppo ...

    Its observation space must be the env's (train it on the same obs mode); say which with ``--obs-mode``."""
    import stable_baselines3  # the locomotion / test extras

    cls = getattr(stable_baselines3, algo, None)
    if cls is None:
        raise ConfigError(f"algo={algo!r}: not a stable_baselines3 algorithm; use PPO, SAC, TD3, A2C, DDPG or DQN")
    if not Path(path).exists():
        raise ConfigError(f"path={path!r}: no saved SB3 model there")
    model = cls.load(path, device="cpu")
    if model.observation_space != spec.observation_space:
        raise ConfigError(f"the SB3 model at {path} observes {model.observation_space}, the env gives "
                          f"{spec.observation_space}: evaluate it with the obs mode it was trained on (--obs-mode)")
    return SB3Policy(model, deterministic)


__all__ = ["SB3Policy", "SubmittedFactory", "SubmittedPolicy", "load_factory", "policy_spec", "sb3"]
