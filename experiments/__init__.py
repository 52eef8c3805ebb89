"""The experiments: one script per result, run as ``python -m experiments.NAME``.

:mod:`experiments._common` is the shared preamble (argument parser, tables, timing,
parallel sweeps); :mod:`experiments.harness` holds evaluation code several scripts use.
"""
