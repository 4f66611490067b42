# @package hydra.launcher
# Ray launcher attached to a running cluster: hydra/launcher=ray_attach
# hydra.launcher.ray.init.address=HOST:PORT (default auto: the cluster this node belongs to).
# hydra-ray-launcher 1.2.2 always passes object_store_memory to ray.init, which Ray 2.x
# refuses when connecting to an existing cluster; null leaves it to the cluster.
defaults:
  - ray

ray:
  init:
    address: auto
    object_store_memory: null
