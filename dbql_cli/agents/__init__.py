"""Agents (spec §3): DQN and the DBQL family, on shared networks, buffers and targets."""
