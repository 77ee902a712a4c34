"""Benchmarks: scripts that print their figures and write JSON.

Each module here is runnable as ``python -m benchmarks.NAME [--smoke] [--out DIR]``
and built on :mod:`benchmarks._harness`; ``python -m benchmarks`` runs them all.
"""
