"""Boundary checks: convert user input to arrays and raise clear errors.

Every public entry point calls these once; the numerical core then trusts its inputs.
Messages follow the pattern ``Expected <name> with <what>, got <what was given>``.
"""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np

from phasefilter._core.types import FloatArray


def _describe(x: Any) -> str:
    if isinstance(x, np.ndarray):
        return f"array with shape {x.shape}"
    return f"{type(x).__name__}"


def check_float_array(x: Any, name: str, ndim: int, allow_nan: bool = False) -> FloatArray:
    """Convert ``x`` to a float64 array of ``ndim`` dimensions.

    Parameters
    ----------
    x : array_like
        The value to check.
    name : str
        Argument name used in error messages.
    ndim : int
        Required number of dimensions.
    allow_nan : bool
        If True NaN is accepted (it marks missing data); infinities never are.

    Returns
    -------
    array, dtype float64

    Raises
    ------
    TypeError
        If ``x`` cannot be read as numbers.
    ValueError
        If the dimensionality is wrong or values are not finite.
    """
    if isinstance(x, (str, bytes)) or x is None:
        raise TypeError(f"Expected {name} as an array of numbers, got {type(x).__name__}")
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"Expected {name} as an array of numbers, got {_describe(x)}") from exc
    if arr.ndim != ndim:
        raise ValueError(f"Expected {name} with {ndim} dimension(s), got shape {arr.shape}")
    if allow_nan:
        if np.isinf(arr).any():
            raise ValueError(f"Expected {name} without infinite values (NaN marks missing data)")
    elif not np.isfinite(arr).all():
        raise ValueError(f"Expected {name} with finite values, got NaN or inf")
    return arr


def check_scalar(
    x: Any,
    name: str,
    minimum: float | None = None,
    maximum: float | None = None,
    strict_min: bool = False,
) -> float:
    """Return ``x`` as a finite float inside ``[minimum, maximum]`` (or ``(minimum, ...]``)."""
    if isinstance(x, bool) or not isinstance(x, (numbers.Real, np.floating, np.integer)):
        raise TypeError(f"Expected {name} as a real number, got {type(x).__name__}")
    value = float(x)
    if not np.isfinite(value):
        raise ValueError(f"Expected {name} finite, got {value}")
    if minimum is not None:
        if strict_min and value <= minimum:
            raise ValueError(f"Expected {name} > {minimum}, got {value}")
        if not strict_min and value < minimum:
            raise ValueError(f"Expected {name} >= {minimum}, got {value}")
    if maximum is not None and value > maximum:
        raise ValueError(f"Expected {name} <= {maximum}, got {value}")
    return value


def check_int(x: Any, name: str, minimum: int | None = None) -> int:
    """Return ``x`` as an int, at least ``minimum``."""
    if isinstance(x, bool) or not isinstance(x, (numbers.Integral, np.integer)):
        raise TypeError(f"Expected {name} as an integer, got {type(x).__name__}")
    value = int(x)
    if minimum is not None and value < minimum:
        raise ValueError(f"Expected {name} >= {minimum}, got {value}")
    return value


def check_bool(x: Any, name: str) -> bool:
    """Return ``x`` if it is True or False (numpy's too): a string such as "no" is refused."""
    if not isinstance(x, (bool, np.bool_)):
        raise TypeError(f"Expected {name} as True or False, got {_describe(x)}")
    return bool(x)


def check_choice(x: Any, name: str, choices: tuple[str, ...]) -> str:
    """Return ``x`` if it is one of ``choices``."""
    if x not in choices:
        raise ValueError(f"Expected {name} to be one of {choices}, got {x!r}")
    return str(x)


def check_noise_std(x: Any, name: str, n: int) -> FloatArray:
    """A standard deviation for each of ``n`` DoFs: a scalar or a length-``n`` vector, >= 0."""
    if isinstance(x, (str, bytes)) or x is None:
        raise TypeError(f"Expected {name} as a number or {n} numbers, got {_describe(x)}")
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim > 1 or (arr.ndim == 1 and arr.shape[0] != n):
        raise ValueError(
            f"Expected {name} as one value or {n} values (one per DoF), got shape {arr.shape}"
        )
    if not np.isfinite(arr).all() or (arr < 0).any():
        raise ValueError(f"Expected {name} finite and >= 0, got {arr.tolist()}")
    return np.array(np.broadcast_to(arr, (n,)))


def check_observations(t_obs: Any, y_obs: Any, n_human: int) -> tuple[FloatArray, FloatArray]:
    """Check a batch of human observations.

    Parameters
    ----------
    t_obs : array_like, shape (n_obs,)
        Seconds since the onset of the human movement; any order, finite, >= 0.
    y_obs : array_like, shape (n_obs, n_human)
        Observed human DoFs; NaN marks an occluded component.
    n_human : int
        Number of human DoFs P of the model.

    Returns
    -------
    t_obs : array, shape (n_obs,)
    y_obs : array, shape (n_obs, n_human)
    """
    t = check_float_array(t_obs, "t_obs", ndim=1)
    if t.size and t.min() < 0:
        raise ValueError(
            f"Expected t_obs >= 0 (seconds since the onset), got {float(t.min()):.6g}; "
            "re-base the times to the onset (phasefilter.detect_onset)"
        )
    y = np.asarray(y_obs, dtype=np.float64) if not isinstance(y_obs, (str, bytes)) else y_obs
    if isinstance(y, np.ndarray) and y.ndim == 1 and t.shape[0] == 1 and y.shape[0] == n_human:
        y = y[None, :]
    y = check_float_array(y, "y_obs", ndim=2, allow_nan=True)
    if y.shape != (t.shape[0], n_human):
        raise ValueError(
            f"Expected y_obs with shape (n_obs, n_human) = ({t.shape[0]}, {n_human}), got {y.shape}"
        )
    check_magnitude(y, "y_obs")
    return t, y


#: No observation in any unit is this large; beyond it the Gaussian algebra overflows.
MAX_MAGNITUDE = 1e15


def check_magnitude(y: FloatArray, name: str) -> None:
    """``ValueError`` for values beyond :data:`MAX_MAGNITUDE` (NaN allowed)."""
    big = np.nanmax(np.abs(y)) if np.isfinite(y).any() else 0.0
    if big > MAX_MAGNITUDE:
        raise ValueError(
            f"Expected {name} of at most {MAX_MAGNITUDE:.0e} in size, got {big:.3g}: a corrupt "
            "sample or a wrong unit"
        )


def check_phase_times(t: Any, name: str = "t") -> FloatArray:
    """Check query times: 1-D, finite (seconds)."""
    arr = check_float_array(t, name, ndim=1)
    return arr
