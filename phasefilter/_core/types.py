"""The array type aliases every module of the package uses.

``FloatArray`` is any float64 numpy array and ``IntArray`` any index array; shapes are
stated in each function's docstring, not in the type.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

__all__ = ["FloatArray", "IntArray"]
