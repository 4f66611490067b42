"""``dbql report``: figures and tables from run directories (spec §7).

Modules, in data-flow order: ``load`` (discover runs, tidy frames, skipped list) →
``smoothing`` (SMA, LOESS, seed means) → ``analysis`` (curves, learned?, thresholds,
strict/partial/none) → ``figures`` and ``tables`` → ``html`` (report.html, report.md);
``build`` ties them together and ``cli`` is the command. Reads run-dir files only
(no torch).
"""
