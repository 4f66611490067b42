# episodes.csv, timers.json, summary.json (always written; the run directory's contract)
csv: true
