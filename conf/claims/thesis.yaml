# The checkable claims of the thesis's chapter 7, as data: `dbql report RUN_DIRS --claims thesis`.
# Each claim: the sentence (`says`) and its line in `source`; the preset whose runs it needs;
# the cell it selects (env, agent, exploration, n, or any config key such as agent.mask); the
# expected outcome (`expect`) in the vocabulary of dbql_cli/report/claims.py (learns,
# does_not_learn, reaches, improves_with_n: strict|partial, better_than: CELL,
# faster_than: CELL); `seeds`: how many seeds must show it (default: all); `measure`: grp
# (default) or return; `setting`: the thesis's setting the claim depends on.
# The thesis reads its exploration results from DSMC return and GRP plots that "show a high
# correlation" (l. 814), its n-step results from DSMC return plots (Fig. 7.7, 7.9, 7.10).
source: ../shared/seed/000_83e2c9e983eb91a1.txt
measure: grp
claims:
  # -- RQ 1.1: the action-space explosion (§7.1.1, §7.1.3) -------------------------------------
  - id: elevators-dqn
    line: 814
    says: on Elevators the DQN agent using ϵ-greedy [...] not able to learn
    preset: thesis_exploration
    setting: MoGym's DQN, unmasked (agent.mask=false)
    cell: {env: elevators, agent: dqn, exploration: egreedy, agent.mask: false}
    expect: does_not_learn
  - id: elevators-dbql
    line: 814
    says: DBQL using the simplest exploration technique, ϵ-greedy, is also successful
    preset: thesis_exploration
    cell: {env: elevators, agent: dbql, exploration: egreedy}
    expect: learns
  - id: firewire-dqn
    line: 823
    says: all agents except the DQN agent can learn successfully on this environment
    preset: thesis_exploration
    setting: MoGym's DQN, unmasked (agent.mask=false)
    cell: {env: firewire, agent: dqn, exploration: egreedy, agent.mask: false}
    expect: does_not_learn
  # -- exploration on Elevators (§7.1.1) -----------------------------------------------------
  - id: elevators-icm
    line: 814
    says: the ICM, RND and NoisyNet DBQL agents are not able to learn
    preset: thesis_exploration
    cell: {env: elevators, agent: dbql, exploration: icm}
    expect: does_not_learn
  - id: elevators-rnd
    line: 814
    says: the ICM, RND and NoisyNet DBQL agents are not able to learn
    preset: thesis_exploration
    cell: {env: elevators, agent: dbql, exploration: rnd}
    expect: does_not_learn
  - id: elevators-noisynet
    line: 814
    says: the ICM, RND and NoisyNet DBQL agents are not able to learn
    preset: thesis_exploration
    cell: {env: elevators, agent: dbql, exploration: noisynet}
    expect: does_not_learn
  - id: elevators-goexplore_icm
    line: 814
    says: both Stochastic Go-Explore variants can learn on this environment
    preset: thesis_exploration
    cell: {env: elevators, agent: dbql, exploration: goexplore_icm}
    expect: learns
  - id: elevators-goexplore_rnd
    line: 814
    says: both Stochastic Go-Explore variants can learn on this environment
    preset: thesis_exploration
    cell: {env: elevators, agent: dbql, exploration: goexplore_rnd}
    expect: learns
  - id: elevators-dbql-beats-goexplore_icm
    line: 814
    says: plain DBQL has on average better policies [...] than the Go-Explore variants
    preset: thesis_exploration
    cell: {env: elevators, agent: dbql, exploration: egreedy}
    expect: {better_than: {env: elevators, agent: dbql, exploration: goexplore_icm}}
  - id: elevators-dbql-beats-goexplore_rnd
    line: 814
    says: plain DBQL has on average better policies [...] than the Go-Explore variants
    preset: thesis_exploration
    cell: {env: elevators, agent: dbql, exploration: egreedy}
    expect: {better_than: {env: elevators, agent: dbql, exploration: goexplore_rnd}}
  # -- Firewire: every DBQL variant learns (§7.1.1) ---------------------------------------------
  - id: firewire-dbql
    line: 823
    says: all agents except the DQN agent can learn successfully on this environment
    preset: thesis_exploration
    cell: {env: firewire, agent: dbql, exploration: egreedy}
    expect: learns
  - id: firewire-noisynet
    line: 823
    says: all agents except the DQN agent can learn successfully on this environment
    preset: thesis_exploration
    cell: {env: firewire, agent: dbql, exploration: noisynet}
    expect: learns
  - id: firewire-icm
    line: 823
    says: all agents except the DQN agent can learn successfully on this environment
    preset: thesis_exploration
    cell: {env: firewire, agent: dbql, exploration: icm}
    expect: learns
  - id: firewire-rnd
    line: 823
    says: all agents except the DQN agent can learn successfully on this environment
    preset: thesis_exploration
    cell: {env: firewire, agent: dbql, exploration: rnd}
    expect: learns
  - id: firewire-goexplore_icm
    line: 823
    says: all agents except the DQN agent can learn successfully on this environment
    preset: thesis_exploration
    cell: {env: firewire, agent: dbql, exploration: goexplore_icm}
    expect: learns
  - id: firewire-goexplore_rnd
    line: 823
    says: all agents except the DQN agent can learn successfully on this environment
    preset: thesis_exploration
    cell: {env: firewire, agent: dbql, exploration: goexplore_rnd}
    expect: learns
  # -- RQ 1.2: Blocksworld, only Go-Explore with ICM (§7.1.1) ---------------------------------
  - id: blocksworld-goexplore_icm
    line: 830
    says: only Stochastic Go-Explore using ICM [...] is able to learn on Blocksworld [...] for one random seed Stochastic Go-Explore cannot learn
    preset: thesis_exploration
    cell: {env: blocksworld, agent: dbql, exploration: goexplore_icm}
    expect: learns
    seeds: 2
  - id: blocksworld-dqn
    line: 830
    says: both DBQL and DQN using the same exploration technique were not able to learn
    preset: thesis_exploration
    setting: MoGym's DQN, unmasked (agent.mask=false)
    cell: {env: blocksworld, agent: dqn, exploration: egreedy, agent.mask: false}
    expect: does_not_learn
  - id: blocksworld-dbql
    line: 830
    says: both DBQL and DQN using the same exploration technique were not able to learn
    preset: thesis_exploration
    cell: {env: blocksworld, agent: dbql, exploration: egreedy}
    expect: does_not_learn
  - id: blocksworld-noisynet
    line: 830
    says: only Stochastic Go-Explore using ICM as prioritizing heuristic is able to learn on Blocksworld
    preset: thesis_exploration
    cell: {env: blocksworld, agent: dbql, exploration: noisynet}
    expect: does_not_learn
  - id: blocksworld-icm
    line: 830
    says: only Stochastic Go-Explore using ICM as prioritizing heuristic is able to learn on Blocksworld
    preset: thesis_exploration
    cell: {env: blocksworld, agent: dbql, exploration: icm}
    expect: does_not_learn
  - id: blocksworld-rnd
    line: 830
    says: only Stochastic Go-Explore using ICM as prioritizing heuristic is able to learn on Blocksworld
    preset: thesis_exploration
    cell: {env: blocksworld, agent: dbql, exploration: rnd}
    expect: does_not_learn
  - id: blocksworld-goexplore_rnd
    line: 830
    says: only Stochastic Go-Explore using ICM as prioritizing heuristic is able to learn on Blocksworld
    preset: thesis_exploration
    cell: {env: blocksworld, agent: dbql, exploration: goexplore_rnd}
    expect: does_not_learn
  # -- RQ 2.1: sample efficiency (§7.2.1, Fig. 7.7: DSMC expected return) ------------------------
  - id: racetrack-dp-converges-n1
    line: 884
    says: Looking at DBQL_DP on Racetrack, the policies for all n-steps converge
    preset: thesis_nstep_episodes
    cell: {env: racetrack, agent: dbql_dp, n: 1}
    expect: learns
    measure: return
  - id: racetrack-dp-converges-n2
    line: 884
    says: Looking at DBQL_DP on Racetrack, the policies for all n-steps converge
    preset: thesis_nstep_episodes
    cell: {env: racetrack, agent: dbql_dp, n: 2}
    expect: learns
    measure: return
  - id: racetrack-dp-converges-n3
    line: 884
    says: Looking at DBQL_DP on Racetrack, the policies for all n-steps converge
    preset: thesis_nstep_episodes
    cell: {env: racetrack, agent: dbql_dp, n: 3}
    expect: learns
    measure: return
  - id: racetrack-dp-higher-n-faster
    line: 884
    says: the policies with a higher n-step converge faster. Thus for the DP agent on Racetrack, sample efficiency increases
    preset: thesis_nstep_episodes
    cell: {env: racetrack, agent: dbql_dp}
    expect: {improves_with_n: strict}
    measure: return
  - id: racetrack-m-improves
    line: 884
    says: For the matrix agent on Racetrack [...] with increasing n-step learning improves for the first 3000 episodes
    preset: thesis_nstep_episodes
    cell: {env: racetrack, agent: dbql_m}
    expect: {improves_with_n: partial}
    measure: return
  - id: cdrive-dp-improves
    line: 891
    says: learning improves nearly strictly for the DP agent except at the very end of training between n-step one and two
    preset: thesis_nstep_episodes
    cell: {env: cdrive, agent: dbql_dp}
    expect: {improves_with_n: partial}
    measure: return
  - id: cdrive-m-improves
    line: 891
    says: training improves only partially for the matrix agent
    preset: thesis_nstep_episodes
    cell: {env: cdrive, agent: dbql_m}
    expect: {improves_with_n: partial}
    measure: return
  - id: cdrive-dp-beats-m
    line: 893
    says: DBQL_DP learns better policies than DBQL_M on Cdrive
    preset: thesis_nstep_episodes
    cell: {env: cdrive, agent: dbql_dp, n: [1, 2, 3]}
    expect: {better_than: {env: cdrive, agent: dbql_m, n: [1, 2, 3]}}
    measure: return
  - id: racetrack-m-beats-dp
    line: 893
    says: while the opposite is true for Racetrack
    preset: thesis_nstep_episodes
    cell: {env: racetrack, agent: dbql_m, n: [1, 2, 3]}
    expect: {better_than: {env: racetrack, agent: dbql_dp, n: [1, 2, 3]}}
    measure: return
  - id: racetrack-m-n3-reaches
    line: 893
    says: at least on Racetrack the agent can find seemingly optimal policies, e.g. after about 5000 episodes of training with n-step three
    preset: thesis_nstep_episodes
    cell: {env: racetrack, agent: dbql_m, n: 3}
    expect: reaches
    measure: return
  # -- RQ 2.2: time efficiency (§7.2.2, Fig. 7.9 and 7.10: DSMC expected return, timeout) --------
  - id: racetrack-timeout-dp-n1-beats-n3
    line: 918
    says: For the DP agent, it seems that the 1-step variant has learned the best policies by the end of training, then the 3-step agent follows
    preset: thesis_nstep_timeout
    cell: {env: racetrack, agent: dbql_dp, n: 1}
    expect: {better_than: {env: racetrack, agent: dbql_dp, n: 3}}
    measure: return
  - id: racetrack-timeout-dp-n3-beats-n2
    line: 918
    says: then the 3-step agent follows and the worst policies were found by the 2-step agents
    preset: thesis_nstep_timeout
    cell: {env: racetrack, agent: dbql_dp, n: 3}
    expect: {better_than: {env: racetrack, agent: dbql_dp, n: 2}}
    measure: return
  - id: racetrack-timeout-m-n2-beats-n1
    line: 918
    says: the 2-step agent has learned better policies at the end of training
    preset: thesis_nstep_timeout
    cell: {env: racetrack, agent: dbql_m, n: 2}
    expect: {better_than: {env: racetrack, agent: dbql_m, n: 1}}
    measure: return
  - id: racetrack-timeout-m-n3-worst
    line: 918
    says: while the three-step agent performs the worst by a large margin
    preset: thesis_nstep_timeout
    cell: {env: racetrack, agent: dbql_m, n: 1}
    expect: {better_than: {env: racetrack, agent: dbql_m, n: 3}}
    measure: return
  - id: cdrive-timeout-dp-n1-fast
    line: 918
    says: A similar pattern applies to the DP agent on Cdrive, where the 1-step agent is also learning the best policies fast
    preset: thesis_nstep_timeout
    cell: {env: cdrive, agent: dbql_dp, n: 1}
    expect: {faster_than: {env: cdrive, agent: dbql_dp, n: 3}}
    measure: return
  - id: cdrive-timeout-dp-n3-worst
    line: 918
    says: but the 2-step agent can catch up at the end of training. Again the 3-step agent performs worst
    preset: thesis_nstep_timeout
    cell: {env: cdrive, agent: dbql_dp, n: 2}
    expect: {better_than: {env: cdrive, agent: dbql_dp, n: 3}}
    measure: return
  - id: cdrive-timeout-m-improves
    line: 918
    says: the matrix agent on Cdrive time efficiency increases clearly with each n-step
    preset: thesis_nstep_timeout
    cell: {env: cdrive, agent: dbql_m}
    expect: {improves_with_n: strict}
    measure: return
    axis: time
