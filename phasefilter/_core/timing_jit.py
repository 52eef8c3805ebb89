"""The compiled EKF time update of stacked ``[z, log zdot, w_H]`` Gaussians (numba).

Imported only when numba is used; :func:`phasefilter.inference.kalman.bank.time_update` is
the entry point and its numpy form the reference the tests hold this to.
"""

import numba
import numpy as np


@numba.njit(cache=True, nogil=True, fastmath=False, boundscheck=False)
def time_update(mean, cov, rate_noise, rate_cap, dt):
    """New arrays: every mean and covariance moved on by ``dt`` seconds.

    Per Gaussian, with ``e = exp(log zdot)``: ``z += e dt``; the covariance ``F P F^T + Q``
    with ``F = [[1, e dt], [0, 1]]`` on the timing block, ``Q`` the log rate's random walk
    (``q e^2 dt^3 / 3``, ``q e dt^2 / 2``, ``q dt``); then the log rate's row and column
    scaled so its variance is at most ``rate_cap`` (a congruence: positive semi-definite).
    """
    B, n = mean.shape
    out_mean = mean.copy()
    out_cov = np.empty_like(cov)
    for b in range(B):
        e = np.exp(mean[b, 1])
        rd = e * dt
        out_mean[b, 0] += rd
        q = rate_noise[b]
        # rows: R = F P (row 0 gains rd times row 1); columns: R F^T (column 0 likewise)
        for j in range(n):
            out_cov[b, 0, j] = cov[b, 0, j] + rd * cov[b, 1, j]
        for i in range(1, n):
            for j in range(n):
                out_cov[b, i, j] = cov[b, i, j]
        for i in range(n):
            out_cov[b, i, 0] = out_cov[b, i, 0] + rd * out_cov[b, i, 1]
        out_cov[b, 0, 0] += q * e * e * dt**3 / 3.0
        out_cov[b, 0, 1] += q * e * dt**2 / 2.0
        out_cov[b, 1, 0] += q * e * dt**2 / 2.0
        out_cov[b, 1, 1] += q * dt
        var = out_cov[b, 1, 1]
        if var > rate_cap[b]:
            s = np.sqrt(rate_cap[b] / var)
            for j in range(n):
                out_cov[b, 1, j] *= s
            for i in range(n):
                out_cov[b, i, 1] *= s
    return out_mean, out_cov
