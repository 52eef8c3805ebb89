"""The joint phase-and-weights extended Kalman filter, one per task (SPEC section 8).

- :mod:`~phasefilter.inference.kalman.bank`: :class:`KalmanBank` (registered as ``"kalman"``),
  its motion model and time update;
- :mod:`~phasefilter.inference.kalman.iterated`: the iterated measurement update.
"""

from phasefilter.inference.kalman.bank import KalmanBank, KalmanBankState

__all__ = ["KalmanBank", "KalmanBankState"]
