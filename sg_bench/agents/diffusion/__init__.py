"""The diffusion agent and its parts."""

from sg_bench.agents.diffusion.agent import DiffusionAgent, make_ema, make_schedulers, select_candidate
from sg_bench.agents.diffusion.normalizer import Normalizer

__all__ = ["DiffusionAgent", "Normalizer", "make_ema", "make_schedulers", "select_candidate"]
