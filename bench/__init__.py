"""dbql's benchmarks: ``make bench`` (``python -m bench.run``) writes ``docs/benchmarks.md``.

Each module ``bench/bench_<name>.py`` exposes ``run(quick: bool = False) -> str``, which
measures dbql against a baseline measured in the same run (these machines are noisy, so
results are ratios) and returns one Markdown section. See :mod:`bench.run`.
"""
