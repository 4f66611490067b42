"""``dbql report``: figures and tables from run directories (spec §7), from run-dir files
only (no torch). Data flow: ``load`` → ``smoothing`` → ``analysis`` → ``seedstats`` →
``figures``, ``tables`` → ``html``; ``build`` ties them together, ``cli`` is the command.
"""
