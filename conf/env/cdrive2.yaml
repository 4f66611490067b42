# QVBS cdrive with 2 coordinates (38 decision states): small, for tests
name: cdrive2
file: cdrive.2.jani
url: https://raw.githubusercontent.com/ahartmanns/qcomp/c7324a311475ba1a3f40e36a324e32f91e766540/benchmarks/mdp/cdrive/cdrive.2.jani
sha256: db0d51549c8c18389f94e6da645cfb8184fb570fbac02422e665d50616b547e0
property: goal
gym_id: dbql/Cdrive2-v0
