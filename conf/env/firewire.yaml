# QVBS firewire_dl, delay=3, deadline=800 (290,017 decision states, 24 actions)
name: firewire
file: firewire_dl.jani
url: https://raw.githubusercontent.com/ahartmanns/qcomp/c7324a311475ba1a3f40e36a324e32f91e766540/benchmarks/mdp/firewire_dl/firewire_dl.jani
sha256: c54030573fd5b817764fd31537847560ccf085c95fbba994234c2b0b9fce745e
property: deadline
parameters:
  delay: 3
  deadline: 800
gym_id: dbql/Firewire-v0
