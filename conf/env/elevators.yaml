# QVBS elevators, variant a, 3 passengers, 3 coins (909 decision states, 41 actions)
name: elevators
file: elevators.a-3-3.jani
url: https://raw.githubusercontent.com/ahartmanns/qcomp/c7324a311475ba1a3f40e36a324e32f91e766540/benchmarks/mdp/elevators/elevators.a-3-3.jani
sha256: 718747b7e69cc168ed5f4e4daf6d6e5080258591399698e555f24e86f2544374
property: goal
gym_id: dbql/Elevators-v0
