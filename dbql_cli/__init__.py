"""dbql: deep reinforcement learning experiments on formal (JANI) models."""

__version__ = "0.1.0"
