"""Robustness campaigns: thousands of randomised episodes on a Dask cluster.

:mod:`.spec` (what a campaign is, from TOML), :mod:`.factors` (what it
varies and how it is drawn), :mod:`.episode` (one episode -> one row),
:mod:`.schema` (the row's columns), :mod:`.dataset` (the Parquet parts and
resume), :mod:`.engine` (the Dask driver), :mod:`.progress`,
:mod:`.stats` / :mod:`.report` / :mod:`.figures` (``twsbr campaign report``),
:mod:`.replay` (one episode again, with a log), :mod:`.cli` (the command).
"""
