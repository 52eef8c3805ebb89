"""Interaction ProMP: fit from demonstrations, condition on human samples, predict (SPEC 3-4).

Why this module is long: the model is one frozen class whose methods (conditioning, the
robot blocks recovered from the human block, prediction over a timing mixture, files) share
the factors it derives once; the learning itself is in :mod:`phasefilter.training.fitting`
and the posterior types in :mod:`phasefilter.model.posterior`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from phasefilter._core import archive
from phasefilter._core import reprs as _repr
from phasefilter._core.linalg import cholesky, design_matrix, kalman_update
from phasefilter._core.types import FloatArray
from phasefilter._core.validation import (
    check_float_array,
    check_int,
    check_noise_std,
    check_observations,
    check_phase_times,
    check_scalar,
)
from phasefilter.model.basis import GaussianBasis
from phasefilter.model.phase_map import PhaseMap
from phasefilter.model.posterior import (
    TrajectoryDistribution,
    WeightPosterior,
    _frozen,
    group_index,
    trajectory_from_weights,
)

MODEL_KIND = "InteractionProMP"
MODEL_VERSION = 1


@dataclass(frozen=True, slots=True)
class InteractionModel:
    """Joint Gaussian over the basis weights of human and robot DoFs (one task).

    The learnt model as data and maths; :class:`phasefilter.InteractionProMP` is this class
    with :meth:`~phasefilter.InteractionProMP.fit`, and is what a user builds. Weight
    vectors are stacked DoF by DoF, human blocks first:
    block ``d`` is ``wbar[d * n_basis:(d + 1) * n_basis]``.

    Attributes
    ----------
    basis : GaussianBasis
    mean : array, shape (n_dofs * n_basis,)
        ``mu_w``.
    cov : array, shape (n_dofs * n_basis, n_dofs * n_basis)
        ``Sigma_w`` after regularisation (see :meth:`fit`).
    noise_var : array, shape (n_dofs,)
        Observation noise variance of each DoF (``Sigma_y`` on the human DoFs), in squared
        DoF units.
    n_human, n_robot : int
        P and Q.
    duration : float
        Nominal duration ``D_nom`` in seconds.
    alpha_mean, alpha_std : float
        Prior ``alpha ~ N(alpha_mean, alpha_std^2)`` of the temporal scaling.
    info : dict
        Fit settings and statistics (JSON-serialisable), kept in saved files.
    noise_time : float
        Correlation time ``tau`` (s) of the human residuals: a sample ``dt`` after the
        previous one has the noise ``Sigma_y (1 + rho) / (1 - rho)``, ``rho = exp(-dt / tau)``
        (:mod:`phasefilter.model.correlation`); 0 (default): independent samples.
    human_cov_factor : array, shape (n_human * n_basis, n_human * n_basis)
        Lower Cholesky factor of the human block of ``cov`` (derived, not an argument).
    robot_gain : array, shape (n_robot * n_basis, n_human * n_basis)
        ``B = Sigma_RH Sigma_HH^-1`` (derived): the robot weights given the human weights
        are ``N(mu_R + B (w_H - mu_H), robot_residual_cov)`` under the prior, and stay so
        after any number of human observations (SPEC section 5).
    robot_residual_cov : array, shape (n_robot * n_basis, n_robot * n_basis)
        ``Sigma_RR - B Sigma_HR`` (derived).
    """

    basis: GaussianBasis
    mean: FloatArray
    cov: FloatArray
    noise_var: FloatArray
    n_human: int
    n_robot: int
    duration: float
    alpha_mean: float
    alpha_std: float
    info: dict[str, Any] = field(default_factory=dict, compare=False)
    noise_time: float = 0.0
    human_cov_factor: FloatArray = field(init=False, repr=False, compare=False)
    robot_gain: FloatArray = field(init=False, repr=False, compare=False)
    robot_residual_cov: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.basis, GaussianBasis):
            raise TypeError(f"Expected basis as a GaussianBasis, got {type(self.basis).__name__}")
        n_human = check_int(self.n_human, "n_human", minimum=1)
        n_robot = check_int(self.n_robot, "n_robot", minimum=0)
        size = (n_human + n_robot) * self.basis.n_basis
        mean = check_float_array(self.mean, "mean", ndim=1)
        cov = check_float_array(self.cov, "cov", ndim=2)
        noise = check_float_array(self.noise_var, "noise_var", ndim=1)
        if mean.shape != (size,) or cov.shape != (size, size):
            raise ValueError(
                f"Expected mean with shape ({size},) and cov ({size}, {size}), "
                f"got {mean.shape} and {cov.shape}"
            )
        if noise.shape != (n_human + n_robot,) or (noise[:n_human] <= 0).any():
            raise ValueError(
                f"Expected noise_var with shape ({n_human + n_robot},), positive on the human "
                f"DoFs, got {noise!r}"
            )
        object.__setattr__(self, "mean", _frozen(mean))
        object.__setattr__(self, "cov", _frozen(cov))
        object.__setattr__(self, "noise_var", _frozen(noise))
        object.__setattr__(self, "n_human", n_human)
        object.__setattr__(self, "n_robot", n_robot)
        for name in ("duration", "alpha_mean", "alpha_std"):
            object.__setattr__(
                self, name, check_scalar(getattr(self, name), name, 0.0, strict_min=True)
            )
        object.__setattr__(
            self, "noise_time", check_scalar(self.noise_time, "noise_time", minimum=0.0)
        )
        n_h = n_human * self.basis.n_basis
        factor = cholesky(0.5 * (cov[:n_h, :n_h] + cov[:n_h, :n_h].T), "human weight covariance")
        object.__setattr__(self, "human_cov_factor", _frozen(factor))
        # w_R | w_H ~ N(mu_R + B (w_H - mu_H), Sigma_RR - B Sigma_HR), B = Sigma_RH Sigma_HH^-1
        gain = np.linalg.solve(factor.T, np.linalg.solve(factor, cov[:n_h, n_h:])).T
        object.__setattr__(self, "robot_gain", _frozen(gain))
        object.__setattr__(
            self, "robot_residual_cov", _frozen(cov[n_h:, n_h:] - gain @ cov[:n_h, n_h:])
        )

    def __repr__(self) -> str:
        phase = self.info.get("phase", "linear")
        demos = self.info.get("n_demos")
        return (
            f"InteractionProMP(n_human={self.n_human}, n_robot={self.n_robot}, "
            f"n_basis={self.n_basis}, duration={self.duration:.4g} s, "
            f"alpha={_repr.estimate(self.alpha_mean, self.alpha_std)}, phase={phase!r}"
            + (f", noise_time={self.noise_time:.3g} s" if self.noise_time else "")
            + (f", n_demos={demos}" if demos is not None else "")
            + ")"
        )

    def with_sensor_noise(self, sensor_std: float | ArrayLike) -> InteractionModel:
        """The same model with another sensor noise on the human DoFs.

        ``Sigma_y`` of human DoF d becomes ``residual_d + sensor_std_d^2``, where the fit
        residual is what :meth:`fit` measured (the previous sensor noise is taken out).

        Parameters
        ----------
        sensor_std : float or array_like, shape (n_human,)
            Standard deviation (DoF units), >= 0.
        """
        new = check_noise_std(sensor_std, "sensor_std", self.n_human)
        old = np.broadcast_to(
            np.asarray(self.info.get("sensor_std", self.info.get("obs_noise", 0.0)), float),
            (self.n_human,),
        )
        noise_var = self.noise_var.copy()
        residual = np.maximum(noise_var[: self.n_human] - old**2, 1e-12)
        noise_var[: self.n_human] = residual + new**2
        info = {**self.info, "sensor_std": new.tolist()}
        return type(self)(
            self.basis,
            self.mean,
            self.cov,
            noise_var,
            self.n_human,
            self.n_robot,
            self.duration,
            self.alpha_mean,
            self.alpha_std,
            info,
            self.noise_time,
        )

    # --------------------------------------------------------------- properties
    @property
    def n_dofs(self) -> int:
        """P + Q."""
        return self.n_human + self.n_robot

    @property
    def n_basis(self) -> int:
        """Bases per DoF N."""
        return self.basis.n_basis

    @property
    def prior(self) -> WeightPosterior:
        """The weight prior as a :class:`WeightPosterior` at the prior mean alpha."""
        return WeightPosterior(
            self.mean, self.cov, PhaseMap.constant(self.alpha_mean, self.duration)
        )

    def phase(self, t: ArrayLike, alpha: float) -> FloatArray:
        """Phase ``z = alpha t / D_nom`` of times ``t`` (seconds)."""
        return alpha * np.asarray(t, dtype=np.float64) / self.duration

    def _check_alpha(self, alpha: Any) -> float:
        if alpha is None:
            return self.alpha_mean
        return check_scalar(alpha, "alpha", minimum=0.0, strict_min=True)

    @property
    def n_human_weights(self) -> int:
        """Size of the human weight blocks, ``n_human * n_basis``."""
        return self.n_human * self.basis.n_basis

    def robot_mean_given_human(self, mean_h: FloatArray) -> FloatArray:
        """Robot weight mean ``mu_R + B (w_H - mu_H)`` given human weight means.

        Parameters
        ----------
        mean_h : array, shape (..., n_human * n_basis)

        Returns
        -------
        array, shape (..., n_robot * n_basis)
        """
        n_h = self.n_human_weights
        return self.mean[n_h:] + (mean_h - self.mean[:n_h]) @ self.robot_gain.T

    def robot_given_human_and_cross(
        self, mean_h: FloatArray, cross_h: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """Robot weight means, and their covariance with another variable, from the human's.

        The robot weights are linear in the human ones (:meth:`robot_mean_given_human`), so
        for any ``s`` jointly Gaussian with ``w_H``, ``Cov(s, w_R) = Cov(s, w_H) B^T``: a
        prediction conditions the robot weights on its timing nodes directly.

        Parameters
        ----------
        mean_h : array, shape (..., n_human * n_basis)
        cross_h : array, shape (..., d, n_human * n_basis)
            ``Cov(s, w_H)``.

        Returns
        -------
        mean_r : array, shape (..., n_robot * n_basis)
        cross_r : array, shape (..., d, n_robot * n_basis)
        """
        # one matrix product (a stacked one loops over the leading axes)
        flat = cross_h.reshape(-1, cross_h.shape[-1]) @ self.robot_gain.T
        return self.robot_mean_given_human(mean_h), flat.reshape(*cross_h.shape[:-1], -1)

    def from_human_posterior(
        self,
        mean_h: FloatArray,
        cov_h: FloatArray,
        phase_map: PhaseMap | float,
        n_observed: int = 0,
    ) -> WeightPosterior:
        """The full weight posterior from a posterior over the human blocks only.

        Observations touch only the human weights, so the robot weights keep their prior
        conditional given the human weights; this recovers the joint Gaussian exactly.

        Parameters
        ----------
        mean_h : array, shape (n_human * n_basis,)
        cov_h : array, shape (n_human * n_basis, n_human * n_basis)
        phase_map : PhaseMap or float
            Its timing (a float: the temporal scaling alpha).
        n_observed : int

        Returns
        -------
        WeightPosterior over all (n_human + n_robot) * n_basis weights.
        """
        mean, cov = self._full_moments(mean_h, cov_h)
        if not isinstance(phase_map, PhaseMap):
            phase_map = PhaseMap.constant(phase_map, self.duration)
        return WeightPosterior(mean, cov, phase_map, n_observed)

    def _full_moments(self, mean_h: FloatArray, cov_h: FloatArray) -> tuple[FloatArray, FloatArray]:
        B = self.robot_gain
        mean = np.concatenate([mean_h, self.robot_mean_given_human(mean_h)])
        cross = B @ cov_h
        cov = np.block([[cov_h, cross.T], [cross, self.robot_residual_cov + cross @ B.T]])
        return mean, 0.5 * (cov + cov.T)

    def mixture_from_human(
        self,
        phase_map: PhaseMap,
        means_h: FloatArray,
        covs_h: FloatArray,
        cov_index: NDArray[np.intp] | None = None,
        n_observed: int = 0,
        components: bool = True,
    ) -> WeightPosterior:
        """A mixture weight posterior from per-component human-block moments.

        Parameters
        ----------
        phase_map : PhaseMap
        means_h : array, shape (n_components, n_human * n_basis)
        covs_h : array, shape (n_groups, n_human * n_basis, n_human * n_basis)
        cov_index : array of int, shape (n_components,), optional
            See :class:`WeightPosterior`.
        n_observed : int
        components : bool
            False: only the moment-matched Gaussian (``mean``, ``cov``), without a full
            covariance per group. The full covariance is affine in the human block's, so
            the groups' average needs only one: for 24 groups of 200 weights this is what
            a final pose costs instead of 24 full covariances.
        """
        means = np.concatenate([means_h, self.robot_mean_given_human(means_h)], axis=1)
        if not components:
            w = phase_map.weights
            index = group_index(w.size, len(covs_h), cov_index)
            group_w = np.bincount(index, weights=w, minlength=len(covs_h))
            mean = w @ means
            dev = means - mean
            cov = self._full_covs(np.tensordot(group_w, covs_h, 1)[None])[0] + (dev.T * w) @ dev
            return WeightPosterior(mean, 0.5 * (cov + cov.T), phase_map, n_observed)
        return WeightPosterior.mixture(
            phase_map, means, self._full_covs(np.asarray(covs_h)), cov_index, n_observed
        )

    def _full_covs(self, covs_h: FloatArray) -> FloatArray:
        """:meth:`_full_moments`' covariance of G human blocks at once, shape (G, n, n)."""
        G, n_h = covs_h.shape[0], covs_h.shape[1]
        B = self.robot_gain
        sym_h = 0.5 * (covs_h + np.swapaxes(covs_h, 1, 2))
        # one GEMM for all groups: B [C_1 .. C_G] (the stacked matmul loops in numpy)
        cross = (B @ sym_h.transpose(1, 0, 2).reshape(n_h, -1)).reshape(-1, G, n_h)
        cross = cross.transpose(1, 0, 2)  # (G, n_r, n_h)
        robot = cross @ B.T
        out = np.empty((G, self.mean.shape[0], self.mean.shape[0]))
        out[:, :n_h, :n_h] = sym_h
        out[:, n_h:, :n_h] = cross
        out[:, :n_h, n_h:] = np.swapaxes(cross, 1, 2)
        residual = self.robot_residual_cov
        out[:, n_h:, n_h:] = 0.5 * (residual + residual.T + robot + np.swapaxes(robot, 1, 2))
        return out

    def predict_phase(
        self,
        z: ArrayLike,
        posterior: WeightPosterior | None = None,
        *,
        full_cov: bool = False,
        include_noise: bool = False,
    ) -> TrajectoryDistribution:
        """Predicted distribution of all DoFs at given phases (no time map involved).

        Parameters
        ----------
        z : array_like, shape (n_steps,)
            Phases (dimensionless; outside [0, 1] as the basis' ``outside`` says).
        posterior : WeightPosterior, optional
            Default the prior; its overall weight mean and covariance are used.
        full_cov, include_noise :
            As in :meth:`predict`.

        Returns
        -------
        TrajectoryDistribution
            Its ``t`` holds the phases ``z``.
        """
        z = check_float_array(np.atleast_1d(np.asarray(z, dtype=np.float64)), "z", ndim=1)
        posterior = self._check_posterior(posterior)
        noise = self.noise_var if include_noise else None
        return trajectory_from_weights(
            self.basis(z), posterior.mean, posterior.cov, self.n_human, noise, full_cov, z
        )

    def final_pose(
        self, posterior: WeightPosterior | None = None, **kwargs: bool
    ) -> TrajectoryDistribution:
        """Distribution of every DoF at the end of the movement (phase 1), one step.

        Every time map reaches phase 1, so this does not depend on the timing; e.g.
        ``model.final_pose(post).robot.mean[0]`` is the robot's final joint mean.
        ``kwargs`` as in :meth:`predict_phase`.
        """
        return self.predict_phase(np.ones(1), posterior, **kwargs)

    def _check_posterior(self, posterior: WeightPosterior | None) -> WeightPosterior:
        if posterior is None:
            return self.prior
        if not isinstance(posterior, WeightPosterior):
            raise TypeError(
                f"Expected posterior as a WeightPosterior, got {type(posterior).__name__}"
            )
        if posterior.mean.shape != self.mean.shape:
            raise ValueError(
                f"Expected posterior with mean shape {self.mean.shape}, got {posterior.mean.shape}"
            )
        return posterior

    # -------------------------------------------------------------- conditioning
    def condition(
        self,
        t_obs: ArrayLike,
        y_obs: ArrayLike,
        alpha: float | None = None,
        prior: WeightPosterior | None = None,
    ) -> WeightPosterior:
        """Condition the weights on human observations (SPEC section 4).

        Parameters
        ----------
        t_obs : array_like, shape (n_obs,)
            Seconds since onset.
        y_obs : array_like, shape (n_obs, n_human)
            Observed human DoFs; NaN marks an occluded component (each sample may miss a
            different subset). All-NaN observations return the prior.
        alpha : float, optional
            Temporal scaling (> 0); default the prior mean ``alpha_mean``.
        prior : WeightPosterior, optional
            Start from this Gaussian instead of the model prior (sequential use).

        Returns
        -------
        WeightPosterior
        """
        alpha = self._check_alpha(alpha)
        t, y = check_observations(t_obs, y_obs, self.n_human)
        if prior is not None and not isinstance(prior, WeightPosterior):
            raise TypeError(f"Expected prior as a WeightPosterior, got {type(prior).__name__}")
        start = self.prior if prior is None else prior
        if start.mean.shape != self.mean.shape:
            raise ValueError(
                f"Expected prior with {self.mean.shape[0]} weights (this model's), "
                f"got {start.mean.shape[0]}"
            )
        observed = ~np.isnan(y)
        H_h = design_matrix(self.basis(self.phase(t, alpha)), observed)
        n_h = self.n_human * self.n_basis
        H = np.zeros((H_h.shape[0], self.mean.shape[0]))
        H[:, :n_h] = H_h
        r = self.noise_var[np.nonzero(observed)[1]]
        mean, cov, _ = kalman_update(start.mean, start.cov, H, y[observed], r)
        return WeightPosterior(
            mean,
            cov,
            PhaseMap.constant(alpha, self.duration),
            start.n_observed + int(observed.sum()),
        )

    def human_posterior(
        self, t: FloatArray, y: FloatArray, alpha: float
    ) -> tuple[FloatArray, FloatArray]:
        """The human block of :meth:`condition` from the model prior, without the rest.

        The human weights' posterior does not depend on the robot blocks (the observations
        see only human DoFs), so it is the Kalman update of the (n_human * n_basis) block
        alone: the same numbers at a fraction of the cost.

        Parameters
        ----------
        t : array, shape (n_obs,), checked (seconds since onset)
        y : array, shape (n_obs, n_human), checked (NaN = not observed)
        alpha : float > 0

        Returns
        -------
        mean : array, shape (n_human * n_basis,)
        cov : array, shape (n_human * n_basis, n_human * n_basis)
        """
        n_h = self.n_human * self.n_basis
        observed = ~np.isnan(y)
        H = design_matrix(self.basis(self.phase(t, alpha)), observed)
        r = self.noise_var[np.nonzero(observed)[1]]
        mean, cov, _ = kalman_update(self.mean[:n_h], self.cov[:n_h, :n_h], H, y[observed], r)
        return mean, cov

    # ---------------------------------------------------------------- prediction
    def predict(
        self,
        t: ArrayLike,
        posterior: WeightPosterior | None = None,
        alpha: float | None = None,
        *,
        full_cov: bool = False,
        include_noise: bool = False,
        min_weight: float = 1e-6,
    ) -> TrajectoryDistribution:
        """Predicted distribution of all DoFs at times ``t`` (SPEC sections 4 and 9).

        Parameters
        ----------
        t : array_like, shape (n_steps,)
            Seconds since onset, mapped to phase by the posterior's phase map.
        posterior : WeightPosterior, optional
            Weights and timing to predict from; default the prior at the mean alpha. A
            posterior whose phase map has several components predicts their moment-matched
            mixture, so the bands include the timing uncertainty.
        alpha : float, optional
            Override the timing with the known scaling ``z = alpha t / D_nom`` (the
            posterior's overall weight mean and covariance are used).
        full_cov : bool
            Also return the (n_dofs, n_dofs) covariance at each time step.
        include_noise : bool
            Add the observation noise ``Sigma_y`` (predict observations rather than the
            underlying trajectory).
        min_weight : float in [0, 1]
            Mixture components lighter than this times the heaviest one are skipped.

        Returns
        -------
        TrajectoryDistribution
            mean and var shape (n_steps, n_dofs); never a (T n_dofs)^2 matrix.
        """
        t = check_phase_times(t, "t")
        posterior = self._check_posterior(posterior)
        min_weight = check_scalar(min_weight, "min_weight", 0.0, 1.0)
        noise = self.noise_var if include_noise else None
        if alpha is not None:
            psi = self.basis(self.phase(t, self._check_alpha(alpha)))
            return trajectory_from_weights(
                psi, posterior.mean, posterior.cov, self.n_human, noise, full_cov, t
            )
        pm = posterior.phase_map.resolve(self.duration)
        keep = np.flatnonzero(pm.weights >= min_weight * pm.weights.max())
        z = pm.component_phases(t)
        if not full_cov and keep.size > 1:
            return self._mixture_prediction(posterior, pm.weights, keep, z[keep], noise, t)
        parts = []
        for c in keep:
            mean, cov = posterior.component(int(c))
            parts.append(
                trajectory_from_weights(
                    self.basis(z[c]), mean, cov, self.n_human, noise, full_cov, t
                )
            )
        if len(parts) == 1:
            return parts[0]
        return TrajectoryDistribution.mixture(parts, pm.weights[keep])

    def _mixture_prediction(
        self,
        posterior: WeightPosterior,
        weights: FloatArray,
        keep: NDArray[np.intp],
        z: FloatArray,
        noise: FloatArray | None,
        t: FloatArray,
    ) -> TrajectoryDistribution:
        """The moment-matched mixture of :meth:`predict` in one pass over the components.

        Equal to mixing :func:`trajectory_from_weights` of every kept component (tested);
        the bases are evaluated once for all components and each covariance group's
        diagonal blocks are used for all its components.
        """
        w = weights[keep] / weights[keep].sum()
        N = self.n_basis
        D = self.mean.shape[0] // N
        psi = self.basis(z)  # (C, n_t, N)
        if posterior.component_means is None:
            means = np.broadcast_to(posterior.mean, (keep.size, posterior.mean.shape[0]))
            covs, group = posterior.cov[None], np.zeros(keep.size, np.intp)
        else:
            means = posterior.component_means[keep]
            covs, group = posterior.component_covs, posterior.cov_index[keep]
        mu = psi @ means.reshape(-1, D, N).transpose(0, 2, 1)  # (C, n_t, D)
        var = np.empty_like(mu)
        for g in np.unique(group):
            members = np.flatnonzero(group == g)
            blocks = covs[g].reshape(D, N, D, N)[np.arange(D), :, np.arange(D), :]  # (D, N, N)
            rows = psi[members].reshape(-1, N)  # (C_g n_t, N)
            var_g = ((rows @ blocks) * rows).sum(axis=-1)  # (D, C_g n_t)
            var[members] = var_g.T.reshape(members.size, -1, D)
        if noise is not None:
            var = var + noise
        mean = np.tensordot(w, mu, axes=1)
        second = np.tensordot(w, np.maximum(var, 0.0) + mu**2, axes=1)
        return TrajectoryDistribution(t, mean, np.maximum(second - mean**2, 0.0), self.n_human)

    # ---------------------------------------------------------------------- files
    def to_arrays(self) -> tuple[dict[str, FloatArray], dict[str, Any]]:
        """Arrays and JSON metadata that describe the model (for :mod:`phasefilter.io`)."""
        arrays = {"mean": self.mean, "cov": self.cov, "noise_var": self.noise_var}
        meta = {
            "n_basis": self.basis.n_basis,
            "basis_width": self.basis.width,
            "outside": self.basis.outside,
            "n_human": self.n_human,
            "n_robot": self.n_robot,
            "duration": self.duration,
            "alpha_mean": self.alpha_mean,
            "alpha_std": self.alpha_std,
            "noise_time": self.noise_time,
            "info": self.info,
        }
        return arrays, meta

    @classmethod
    def from_arrays(cls, arrays: dict[str, Any], meta: dict[str, Any]) -> InteractionModel:
        """Inverse of :meth:`to_arrays`.

        The sizes in ``meta`` (read from a file) are checked against the arrays before
        anything is built from them, so a crafted header cannot make the reader allocate.
        """
        sizes = {key: meta[key] for key in ("n_basis", "n_human", "n_robot")}
        if not all(isinstance(v, int) and not isinstance(v, bool) for v in sizes.values()):
            raise ValueError(f"Expected whole numbers for {sorted(sizes)}, got {sizes}")
        n_weights = (sizes["n_human"] + sizes["n_robot"]) * sizes["n_basis"]
        mean = np.asarray(arrays["mean"])
        if sizes["n_basis"] < 2 or sizes["n_human"] < 1 or mean.shape != (n_weights,):
            raise ValueError(
                f"Expected n_basis >= 2, n_human >= 1 and a mean of (n_human + n_robot) * "
                f"n_basis weights, got {sizes} and a mean of shape {mean.shape}"
            )
        basis = GaussianBasis(int(meta["n_basis"]), float(meta["basis_width"]), meta["outside"])
        return cls(
            basis,
            arrays["mean"],
            arrays["cov"],
            arrays["noise_var"],
            int(meta["n_human"]),
            int(meta["n_robot"]),
            float(meta["duration"]),
            float(meta["alpha_mean"]),
            float(meta["alpha_std"]),
            dict(meta.get("info", {})),
            float(meta.get("noise_time", 0.0)),
        )

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Save to a versioned ``.npz`` file (arrays + JSON header, no pickle).

        Returns the path written (``.npz`` appended if missing).
        """
        arrays, meta = self.to_arrays()
        return archive.save_archive(path, MODEL_KIND, MODEL_VERSION, arrays, {"model": meta})

    @classmethod
    def load(cls, path: str | os.PathLike[str], *, verify: bool = True) -> InteractionModel:
        """Load a file written by :meth:`save`.

        ``verify=False`` loads a file without checksums (with a warning; see
        :func:`phasefilter._core.archive.load_archive`).

        Raises
        ------
        ValueError
            Truncated, corrupt, unverifiable, wrong-kind or wrong-version file.
        """
        arrays, header = archive.load_archive(path, MODEL_KIND, (MODEL_VERSION,), verify=verify)
        archive.require_arrays(arrays, ("mean", "cov", "noise_var"), path)
        try:
            return cls.from_arrays(arrays, header["model"])
        except Exception as exc:  # a header that parses but does not describe a model
            raise ValueError(f"Cannot read {path}: incomplete model header ({exc})") from exc
