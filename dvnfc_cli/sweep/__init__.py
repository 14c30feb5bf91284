"""`dvnfc sweep`: scenario x seed x parameter-grid sweeps on a local process pool or on Ray.

- `plan`: --seeds / --grid parsing, the jobs with their resolved scenarios, keys and run dirs;
- `worker`: one job in a worker process (`run_job`), and when a run directory counts as done;
- `executors`: the `local` process pool and the `ray` executor;
- `tables`: results.csv, summary.csv and the ranking of configurations.

The command itself (resume, progress, report) is `dvnfc_cli.commands.sweep.run_sweep`.
"""
