"""Bring your own policy: `sg-bench evaluate --policy MODULE:FACTORY`, its rows beside ours on the leaderboard, the
bad inputs it refuses, and the Stable-Baselines3 adapter."""

from __future__ import annotations

import json
import textwrap

import gymnasium as gym
import numpy as np
import pytest

import sg_bench  # noqa: F401
from sg_bench.bench.policies import SB3Policy, load_factory
from sg_bench.bench.results import ResultsLog
from sg_bench.cli import main
from sg_bench.envs.rollout import run_episode
from sg_bench.errors import ConfigError

EXAMPLE = "examples/random_policy.py:make_policy"


def evaluate(*extra):
    return main(["evaluate", "--env", "PineappleBowl-v0", "--episodes", "1", "--quiet", *extra])


def test_the_example_policy_gets_rows_that_the_leaderboard_shows_as_submitted(tmp_path, capsys):
    res = tmp_path / "r.jsonl"
    assert evaluate("--policy", EXAMPLE, "--name", "my_random", "--policy-kwarg", "scale=0.3",
                    "--results", str(res)) == 0
    (row,) = ResultsLog(res).rows()
    policy = row["config"]["policy"]
    assert (row["method"], row["seed"], row["tier"]) == ("my_random", 100000, "quick")
    assert policy["submitted"] and policy["source"] == EXAMPLE and len(policy["sha256"]) == 16
    assert policy["kwargs"] == {"scale": 0.3} and row["config"]["obs_mode"] == "rgbd"
    assert row["config"]["image_size"] == 64, "the factory's declared observation"
    assert "out_of_view_steps" in row, "the same probes as every row"
    assert "--policy-kwarg scale=0.3" in row["command"] and "--name my_random" in row["command"]
    assert evaluate("--expert", "privileged", "--results", str(res)) == 0
    assert main(["leaderboard", "--results", str(res), "--out", str(tmp_path / "lb")]) == 0
    page = (tmp_path / "lb" / "README.md").read_text()
    assert "`my_random` (submitted)" in page and "`expert_privileged` |" in page
    assert f"`my_random`: `{EXAMPLE}` (sha256 `{policy['sha256']}`" in page
    capsys.readouterr()
    # the same policy and seed: the same episode (its randomness comes from reset(seed))
    again = tmp_path / "again.jsonl"
    assert evaluate("--policy", EXAMPLE, "--name", "my_random", "--policy-kwarg", "scale=0.3",
                    "--results", str(again)) == 0
    assert ResultsLog(again).rows()[0]["config_hash"] == row["config_hash"]


def _policy_file(tmp_path, body: str) -> str:
    path = tmp_path / "mine.py"
    path.write_text(textwrap.dedent(body))
    return str(path)


GOOD = """
import numpy as np

class P:
    def reset(self, seed=None):
        self.t = 0
    def act(self, obs, info):
        self.t += 1
        return {action}

def make(spec):
    return P()
"""


@pytest.mark.parametrize("policy, message", [
    ("nomodule_xyz:make", r"nomodule_xyz does not import \(ModuleNotFoundError"),
    ("examples/random_policy.py:nope", "has no callable 'nope'; it has .*make_policy"),
    ("examples/missing.py:make", "no file examples/missing.py"),
    ("justaname", "give MODULE:FACTORY"),
])
def test_a_policy_that_cannot_be_loaded_is_refused_before_any_episode(policy, message, tmp_path, capsys):
    res = tmp_path / "r.jsonl"
    assert evaluate("--policy", policy, "--name", "x", "--results", str(res)) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert not res.exists()
    with pytest.raises(ConfigError, match=message):
        load_factory(policy)


def test_a_module_that_raises_on_import_and_a_factory_that_returns_no_policy(tmp_path, capsys):
    res = tmp_path / "r.jsonl"
    broken = _policy_file(tmp_path, "raise RuntimeError('boom')\n")
    assert evaluate("--policy", f"{broken}:make", "--name", "x", "--results", str(res)) == 2
    assert "does not import (RuntimeError: boom)" in capsys.readouterr().err
    none = _policy_file(tmp_path, "def make(spec):\n    return 42\n")
    assert evaluate("--policy", f"{none}:make", "--name", "x", "--results", str(res)) == 2
    assert "is not a Policy: it lacks reset and act" in capsys.readouterr().err
    assert not res.exists()
    assert evaluate("--policy", EXAMPLE, "--results", str(res)) == 2
    assert "--policy needs --name" in capsys.readouterr().err


@pytest.mark.parametrize("action, message", [
    ("np.zeros(3)", "episode seed 100000, step 0: the policy returned an action of shape \\(3,\\)"),
    ("np.full(7, np.nan) if self.t > 4 else np.zeros(7)", "episode seed 100000, step 4: the policy returned NaN"),
    ("1 / 0 if self.t > 2 else np.zeros(7)", "episode seed 100000, step 2: .*act raised ZeroDivisionError"),
])
def test_a_policy_that_fails_mid_episode_stops_or_is_recorded(action, message, tmp_path, capsys):
    path = _policy_file(tmp_path, GOOD.format(action=action))
    res = tmp_path / "r.jsonl"
    args = ["--policy", f"{path}:make", "--name", "mine", "--obs-mode", "state", "--results", str(res)]
    assert evaluate(*args) == 3
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    import re
    assert re.search(message, err), err
    assert not res.exists() or ResultsLog(res).rows() == []
    assert main(["evaluate", "--env", "PineappleBowl-v0", "--episodes", "2", "--quiet", *args,
                 "--on-error", "record"]) == 0
    rows = ResultsLog(res).rows()
    assert [r["seed"] for r in rows] == [100000, 100001] and not any(r["success"] for r in rows)
    assert all(re.search(message.replace("100000", r"\d+"), r["policy_error"]) for r in rows)


def test_the_sb3_adapter_evaluates_a_tiny_ppo(tmp_path, capsys):
    from stable_baselines3 import PPO

    env = gym.make("sg_bench/PineappleBowl-v0", obs_mode="state")
    model = PPO("MultiInputPolicy", env, n_steps=64, batch_size=32, n_epochs=1, seed=0, device="cpu",
                policy_kwargs={"net_arch": [16]})
    model.learn(128)
    model.save(tmp_path / "ppo.zip")
    policy = SB3Policy(PPO.load(tmp_path / "ppo.zip", device="cpu"))
    a = run_episode(env, policy, 100000, max_steps=20)
    b = run_episode(env, policy, 100000, max_steps=20)
    assert a.steps == b.steps == 20 and a.subtask_success == b.subtask_success
    obs, _ = env.reset(seed=3)
    np.testing.assert_allclose(policy.act(obs, {}), model.predict(obs, deterministic=True)[0], atol=1e-6)
    env.close()
    res = tmp_path / "r.jsonl"
    assert evaluate("--policy", "sg_bench.bench.policies:sb3", "--policy-kwarg", f"path={tmp_path / 'ppo.zip'}",
                    "--name", "tiny_ppo", "--obs-mode", "state", "--results", str(res)) == 0
    (row,) = ResultsLog(res).rows()
    assert row["method"] == "tiny_ppo" and row["config"]["policy"]["version"] == sg_bench.__version__
    assert evaluate("--policy", "sg_bench.bench.policies:sb3", "--policy-kwarg", f"path={tmp_path / 'ppo.zip'}",
                    "--name", "tiny_ppo", "--obs-mode", "rgbd", "--results", str(tmp_path / "x.jsonl")) == 2
    assert "evaluate it with the obs mode it was trained on" in capsys.readouterr().err
    json.dumps(row)  # rows stay plain JSON
