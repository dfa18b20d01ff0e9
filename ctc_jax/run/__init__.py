"""The host loop around the compiled training: the runner, checkpoints, logs, plots, pacing and the
checks and builds before a run (``setup.prepare``)."""
