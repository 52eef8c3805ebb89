"""Short, readable representations shared by the value objects (shapes and key numbers)."""

from __future__ import annotations

import math


def num(x: float) -> str:
    """A number at 4 significant digits."""
    return f"{float(x):.4g}"


def estimate(value: float, std: float) -> str:
    """``value ± std`` with the std at 2 significant digits and the value to the same place.

    ``estimate(0.80423, 0.01234) == "0.804 ± 0.012"``; a zero or non-finite std gives the
    value at 4 significant digits.
    """
    value, std = float(value), float(std)
    if not math.isfinite(std) or std <= 0.0 or not math.isfinite(value):
        return f"{value:.4g} ± {std:.2g}"
    decimals = max(0, 1 - math.floor(math.log10(std)))
    if decimals > 8 or abs(value) >= 1e6:
        return f"{value:.4g} ± {std:.2g}"
    return f"{value:.{decimals}f} ± {std:.{decimals}f}"


def array(values: object) -> str:
    """An array by its shape and range, never its whole contents."""
    import numpy as np

    arr = np.asarray(values, dtype=np.float64)
    if arr.size == 0:
        return f"array(shape={arr.shape})"
    return f"array(shape={arr.shape}, {num(arr.min())}..{num(arr.max())})"


def state(obj: object, count: str) -> str:
    """An estimator state by its sizes and counters, never its arrays."""
    mean = obj.mean  # type: ignore[attr-defined]
    return (
        f"{type(obj).__name__}({count}={mean.shape[0]}, n_state={mean.shape[1]}, "
        f"t={obj.t:.4g} s, n_observed={obj.n_observed}, "  # type: ignore[attr-defined]
        f"n_outliers={obj.n_outliers})"  # type: ignore[attr-defined]
    )
