# NoisyNet: factorized Gaussian noisy layers (Fortunato et al. 2018) replace the network's
# linear layers; no ε. Noise is resampled per decision (acting) and per learning step
# (online and target independently); checkpoints, greedy evaluation and dsmc use μ.
defaults:
  - /schema/exploration/noisynet@_here_
  - _self_

name: noisynet
sigma0: 0.5          # σ init σ0/√fan_in (the paper's 0.5; many implementations use 0.1)
