"""benchmarks/train_step.py: what a variant's name resolves to, and the names it refuses."""

from __future__ import annotations

import pytest

from sg_bench.agents import make_config
from tests.bench import benchmark_script

train_step = benchmark_script("train_step")


def test_a_variant_is_the_tier_recipe_with_its_changes():
    method, cfg, compiled = train_step.variant_config("scene_graph")
    assert (method, compiled) == ("scene_graph", False)
    assert cfg == make_config("scene_graph", "quick", val_episodes=1), "no change: the recipe the sweep trains"
    _, cfg, compiled = train_step.variant_config("scene_graph:learned+small_head+compile")
    assert cfg.encoder.appearance == "learned" and cfg.diffusion.down_dims == (16, 32, 64) and compiled
    _, cfg, _ = train_step.variant_config("rgb:fp32+default_layout+diffusion.kernel_size=3")
    assert (cfg.train.bf16, cfg.encoder.channels_last, cfg.diffusion.kernel_size) == (False, False, 3)
    assert train_step.variant_config("rgb")[1].train.bf16, "the quick tier's camera recipe is bf16"


@pytest.mark.parametrize("name, said", [("rgb:fast", "neither a --set override"),
                                        ("rgb:diffusion.bogus=3", "has no field 'bogus'"),
                                        ("nope", "use one of")])
def test_a_wrong_variant_says_what_to_write(name, said):
    with pytest.raises(SystemExit, match=said):
        train_step.variant_config(name)


def test_variants_split_on_commas_outside_brackets():
    assert train_step.split_variants("rgb,scene_graph:diffusion.down_dims=[16,32,64]+learned,oracle_state") == [
        "rgb", "scene_graph:diffusion.down_dims=[16,32,64]+learned", "oracle_state"]
