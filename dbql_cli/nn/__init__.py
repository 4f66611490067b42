"""Networks, the learning core (one :class:`~.learner.Learner` interface, a ``torch`` and a
``numba`` implementation), the numba kernels and the checkpoint format. Below agents and
exploration; torch is imported only by the ``torch`` implementation and by checkpoints."""
