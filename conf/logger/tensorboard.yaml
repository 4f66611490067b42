# TensorBoard event files in <run dir>/tb/ (docs/tracking.md)
tensorboard: true
