"""Networks, the learner (a ``torch`` and a ``numba`` implementation), the numba kernels and
the checkpoint format; torch is imported only by the ``torch`` implementation and checkpoints."""
