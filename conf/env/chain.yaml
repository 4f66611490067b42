# Combination lock (hard exploration, issue 8): 10 positions, 4 actions; the wrong one ends
# the episode with a small decoy reward; one-hot observation (generators/chain.py)
name: chain
generator: chain
noise: 0.05
property: goal
automaton: agent
actions: label
bad_reward: 1.0   # a decoy: failing pays a little, so a greedy agent that has not seen the goal prefers it
max_steps: 100
gym_id: dbql/Chain-v0
