"""The agents: one diffusion policy with interchangeable observation encoders (torch starts here).

    from sg_bench.agents import Agent, make_config, train, evaluate
    cfg = make_config("scene_graph", "quick")
    train(cfg, "data/pineapple_bowl", "runs/sg")            # resumable
    agent = Agent.from_checkpoint("runs/sg/last.pt")
    records = evaluate(agent, episodes=50)                   # seeds 100000.. (training demos use 0..)
"""

from sg_bench.agents.config import AgentConfig, DiffusionConfig, EncoderConfig, ObsConfig, TrainConfig
from sg_bench.agents.diffusion import DiffusionAgent
from sg_bench.agents.evaluate import EVAL_SEED, evaluate
from sg_bench.agents.presets import METHODS, PRESETS, TIER_NAMES, make_config
from sg_bench.agents.train import train

Agent = DiffusionAgent

__all__ = ["Agent", "AgentConfig", "DiffusionAgent", "DiffusionConfig", "EVAL_SEED", "EncoderConfig", "METHODS",
           "ObsConfig", "PRESETS", "TIER_NAMES", "TrainConfig", "evaluate", "make_config", "train"]
