"""Evaluation harnesses the experiment scripts (and their tests) share.

- :mod:`~experiments.harness.coverage`: is a reported std a promise kept (phase and alpha
  coverage and NEES of an online filter over seeded streams);
- :mod:`~experiments.harness.sessions`: recorded synthetic sessions and the smoother
  against the forward filter on them.
"""
