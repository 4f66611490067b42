"""``dbql report``: figures and tables from run directories (spec §7).

Modules, in data-flow order: ``load`` (discover runs, tidy frames, skipped list) →
``smoothing`` (SMA, LOESS, seed means) → ``analysis`` (curves, learned?, better than
random, thresholds, stability, strict/partial/none — all from the data, never from a
smoothed line) → ``seedstats`` (rliable: IQM, probability of improvement, performance
profiles) → ``figures`` and ``tables`` → ``html`` (report.html, report.md);
``build`` ties them together and ``cli`` is the command. Reads run-dir files only
(no torch).
"""
