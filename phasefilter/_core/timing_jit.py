"""The compiled EKF time update of stacked ``[z, log zdot, w_H]`` Gaussians (numba).

Imported only when numba is used; :func:`phasefilter.inference.kalman.bank.time_update` is
the entry point and its numpy form the reference the tests hold this to.
"""

import numba
import numpy as np

from phasefilter._core.update_jit import predict_one


@numba.njit(cache=True, nogil=True, fastmath=False, boundscheck=False)
def time_update(mean, cov, rate_noise, rate_cap, dt):
    """New arrays: every mean and covariance moved on by ``dt[b]`` seconds.

    Per Gaussian :func:`~phasefilter._core.update_jit.predict_one`: ``z += e dt`` with
    ``e = exp(log zdot)``, the covariance ``F P F^T + Q``, the log rate variance capped at
    ``rate_cap[b]``.
    """
    out_mean = mean.copy()
    out_cov = np.empty_like(cov)
    for b in range(mean.shape[0]):
        out_mean[b, 0] += predict_one(
            cov[b], out_cov[b], mean[b, 1], rate_noise[b], dt[b], rate_cap[b]
        )
    return out_mean, out_cov
