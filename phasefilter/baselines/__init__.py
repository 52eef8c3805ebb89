"""Methods we compare against: the time-aligned (DTW) Interaction ProMP (SPEC section 7)."""

from phasefilter.baselines.time_aligned import TimeAlignedProMP

__all__ = ["TimeAlignedProMP"]
