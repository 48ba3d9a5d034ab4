"""Whether a learned cell was trained under its tier's current recipe: the config the sweep would train now,
its length resolved for the store's training windows, against the config a row records; and what the
leaderboard says of a comparison that includes an earlier recipe."""

import dataclasses

import pandas as pd

from sg_bench.agents import make_config
from sg_bench.agents.config import config_to_dict
from sg_bench.agents.dataset import with_windows
from sg_bench.agents.presets import with_task
from sg_bench.bench.evaluate import EvalConfig
from sg_bench.bench.recipe import CURRENT, EARLIER, UNVERIFIED, recipe_of, row_recipes, worst
from sg_bench.bench.results import ResultsLog
from sg_bench.cli import main
from tests.bench.test_aggregate import _rows

PB, TT = "sg_bench/PineappleBowl-v0", "sg_bench/ThrowTrash-v0"
WINDOWS = 30_000  # 40 passes of batch 64: 18750 steps, inside the quick tier's 12k..30k


def _trained(method, env_id, windows=WINDOWS, seed=0):
    return config_to_dict(with_windows(with_task(make_config(method, "quick", seed=seed), env_id), windows))


def test_the_sweeps_config_is_current_and_a_changed_one_is_earlier():
    cfg = _trained("scene_graph", PB)
    assert cfg["train"]["steps"] == 18750
    assert recipe_of(cfg, PB, WINDOWS) == CURRENT
    assert recipe_of(cfg, PB, None) == UNVERIFIED, "all but the length agrees; the store's size is not known"
    assert recipe_of(cfg, PB, 2 * WINDOWS) == EARLIER, "a longer store asks for more steps than it trained"
    short = cfg | {"train": cfg["train"] | {"steps": 12_000}}
    assert recipe_of(short, PB, WINDOWS) == EARLIER
    learned = cfg | {"encoder": cfg["encoder"] | {"appearance": "learned"}}
    assert recipe_of(learned, PB, WINDOWS) == EARLIER, "another preset: earlier, whatever the length"
    assert recipe_of(learned, PB, None) == EARLIER
    # the task rule: on Spot the camera and graph methods do not read the base velocity and legs
    spot = _trained("scene_graph", TT)
    assert spot["obs"]["proprio_drop"] and recipe_of(spot, TT, WINDOWS) == CURRENT
    seen_all = spot | {"obs": spot["obs"] | {"proprio_drop": []}}
    assert recipe_of(seen_all, TT, WINDOWS) == EARLIER
    assert recipe_of(cfg | {"method": "no_such_method"}, PB, WINDOWS) == EARLIER


def _learned_row(row, cfg, fingerprint, windows=None):
    policy = {"agent_config": cfg, "dataset_fingerprint": fingerprint}
    if windows is not None:
        policy["train_windows"] = windows
    return row | {"env_id": PB, "config": {"policy": policy}}


def test_rows_of_one_store_share_its_windows():
    base = _rows("scene_graph", "PineappleBowl", 1, n=1)[0]
    sg, vo = _trained("scene_graph", PB), _trained("visible_objects", PB)
    rows = [_learned_row(base, sg, "store-a"),  # no windows recorded: the visible_objects row of its store has them
            _learned_row(base, vo, "store-a", WINDOWS),
            _learned_row(base, sg, "store-b"),  # another store: nothing known
            base]  # an expert's row: no recipe
    assert row_recipes(rows) == [CURRENT, CURRENT, UNVERIFIED, None]
    assert worst([CURRENT, None, UNVERIFIED]) == UNVERIFIED and worst([UNVERIFIED, EARLIER]) == EARLIER
    assert worst([None, float("nan")]) is None


def test_the_stores_windows_do_not_change_an_evaluations_identity():
    cfg = EvalConfig(PB, {}, method="scene_graph", tier="quick", policy={"checkpoint": "a.pt", "agent_config": {}})
    with_windows_recorded = dataclasses.replace(cfg, policy=cfg.policy | {"train_windows": WINDOWS,
                                                                          "checkpoint": "b.pt"})
    assert cfg.hash == with_windows_recorded.hash
    assert cfg.hash != dataclasses.replace(cfg, policy=cfg.policy | {"checkpoint_step": 5}).hash


def test_the_leaderboard_says_which_comparison_includes_an_earlier_recipe(tmp_path):
    sg, vo, rgb = (_trained(m, PB) for m in ("scene_graph", "visible_objects", "rgb"))
    vo_old = vo | {"train": vo["train"] | {"steps": 12_000}}
    log = ResultsLog(tmp_path / "results.jsonl")
    for method, k, cfg in (("scene_graph", 18, sg), ("visible_objects", 5, vo_old), ("rgb", 2, rgb)):
        for row in _rows(method, "PineappleBowl", k, n=20):
            log.append(_learned_row(row, cfg, "store-a", WINDOWS))
    out = tmp_path / "lb"
    assert main(["leaderboard", "--results", str(log.path), "--out", str(out)]) == 0
    summary = pd.read_csv(out / "summary.csv").set_index("method")
    assert summary.loc["scene_graph", "recipe"] == CURRENT and summary.loc["visible_objects", "recipe"] == EARLIER
    leads = pd.read_csv(out / "leads.csv").set_index("baseline")
    assert leads.loc["visible_objects", "recipe"] == EARLIER and leads.loc["rgb", "recipe"] == CURRENT
    text = (out / "README.md").read_text()
    assert "Of its 3 learned cells, 2 current, 1 earlier" in text
    section = text[text.index("### Where the scene graph leads"):]
    assert "vs 25 % [11 %, 47 %] (earlier recipe) |" in section
    assert "over `rgb`: leads on 1 of 1 scenarios (PineappleBowl)." in section
    assert "over `visible_objects`: leads on 1 of 1 scenarios (PineappleBowl (earlier recipe))." in section
    rerun = text[text.index("### Cells of an earlier recipe at tier `quick`"):]
    assert "- PineappleBowl: `visible_objects`\n" in rerun and "`scene_graph`" not in rerun
