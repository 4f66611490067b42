# The 6x6 gridworld of the thesis (Fig. 2.4): 144 edge actions, 4 labels; tiny, for tests
name: gridworld
generator: gridworld
noise: 0.1
property: goal
automaton: agent
gym_id: dbql/Gridworld-v0
