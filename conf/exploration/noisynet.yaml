# NoisyNet: factorized Gaussian noisy layers (Fortunato et al. 2018) replace the network's
# linear layers; no ε. Each learning step resamples the online and the target noise
# (independently); acting keeps the online sample until the next learning step
# (resample: learning_step, the thesis's "held constant in between learning") or draws a
# new one before every decision (resample: decision). Checkpoints, greedy evaluation and
# dsmc use μ.
defaults:
  - /schema/exploration/noisynet@_here_
  - _self_

name: noisynet
sigma0: 0.5               # σ init σ0/√fan_in (the paper's 0.5; many implementations use 0.1)
resample: learning_step   # acting noise: learning_step | decision
