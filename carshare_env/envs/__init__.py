"""RL adapters over the core: the PettingZoo parallel env and the Gymnasium single-agent view."""

from carshare_env.envs.parallel import CarShareParallelEnv
from carshare_env.envs.single_agent import CarShareSingleAgentEnv

__all__ = ["CarShareParallelEnv", "CarShareSingleAgentEnv"]
