"""Runs: the closed loop (runner), the plants it drives, scenarios, the run record, metrics and plots."""
