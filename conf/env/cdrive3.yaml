# QVBS cdrive with 3 coordinates (143 decision states)
name: cdrive3
file: cdrive.3.jani
url: https://raw.githubusercontent.com/ahartmanns/qcomp/c7324a311475ba1a3f40e36a324e32f91e766540/benchmarks/mdp/cdrive/cdrive.3.jani
sha256: 760447773b1793e3c05b23002945b4a258be0c69d547c0afc47aa09a0fdd8b80
property: goal
gym_id: dbql/Cdrive3-v0
