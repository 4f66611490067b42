# QVBS blocksworld with 5 blocks (1,125 decision states, 260 actions)
name: blocksworld
file: blocksworld.5.jani
url: https://raw.githubusercontent.com/ahartmanns/qcomp/c7324a311475ba1a3f40e36a324e32f91e766540/benchmarks/mdp/blocksworld/blocksworld.5.jani
sha256: 16309b76278122a284b43d42344b7fad37412f2f11f872216a4991a5a3cadcd6
property: goal
gym_id: dbql/Blocksworld-v0
