# QVBS cdrive with 6 coordinates (737 decision states, 523 actions)
name: cdrive
file: cdrive.6.jani
url: https://raw.githubusercontent.com/ahartmanns/qcomp/c7324a311475ba1a3f40e36a324e32f91e766540/benchmarks/mdp/cdrive/cdrive.6.jani
sha256: d7b39b61ef88db69782f52134a97afbda96045c7ead529307a13351506d8751d
property: goal
gym_id: dbql/Cdrive-v0
