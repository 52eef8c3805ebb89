"""The ground floor: helpers every layer uses, importing nothing else of phasefilter.

- :mod:`~phasefilter._core.validation`: boundary checks (``check_*``) with clear errors;
- :mod:`~phasefilter._core.reprs`: short, readable reprs;
- :mod:`~phasefilter._core.linalg`: Cholesky-based Gaussian algebra;
- :mod:`~phasefilter._core.quadrature`: Gauss-Hermite nodes of a timing Gaussian;
- :mod:`~phasefilter._core.archive`: versioned, checksummed ``.npz`` files;
- :mod:`~phasefilter._core.kernels`, :mod:`~phasefilter._core.basis_jit`,
  :mod:`~phasefilter._core.map_jit`, :mod:`~phasefilter._core.map_kernels`: the compiled
  (numba) kernels and their numpy references.
"""
