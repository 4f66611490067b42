# Combination-lock chain (hard exploration, issue 8): 12 positions, 3 actions, the wrong
# one resets to the start; one-hot observation (no feature grows along it; generators/chain.py)
name: chain
generator: chain
noise: 0.05
property: goal
automaton: agent
actions: label
max_steps: 100
