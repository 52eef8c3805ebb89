"""Test helpers shipped with the package: exact references and hypothesis strategies.

- :mod:`~phasefilter.testing.references`: exact batch Gaussian conditioning, written plainly;
- :mod:`~phasefilter.testing.strategies`: hypothesis strategies (needs ``hypothesis``).
"""
