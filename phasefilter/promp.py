"""Interaction ProMP: fit from demonstrations, condition on human samples, predict (SPEC 3-4)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from phasefilter import _repr, io, noise
from phasefilter._linalg import cholesky, design_matrix, kalman_update
from phasefilter._validation import (
    check_choice,
    check_float_array,
    check_int,
    check_noise_std,
    check_observations,
    check_phase_times,
    check_scalar,
)
from phasefilter.basis import GaussianBasis
from phasefilter.demos import Demonstration, check_demonstrations
from phasefilter.phase import PhaseMap

FloatArray = NDArray[np.float64]

MODEL_KIND = "InteractionProMP"
MODEL_VERSION = 1


def _frozen(arr: ArrayLike) -> FloatArray:
    out = np.array(arr, dtype=np.float64)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, slots=True)
class WeightPosterior:
    """Gaussian (or Gaussian mixture) over the stacked weights ``wbar``, with its timing.

    The posterior is a mixture over the components of its :class:`phasefilter.PhaseMap`:
    component c has the time map ``z_c(t)`` and the weight Gaussian
    ``N(component_means[c], component_covs[cov_index[c]])``; without component moments
    every component shares ``(mean, cov)`` (timing independent of the weights).
    :meth:`InteractionProMP.predict` integrates over the components, so trajectory bands
    widen when the timing is uncertain.

    Attributes
    ----------
    mean : array, shape (n_dofs * n_basis,)
        Mean of the weights (over all components).
    cov : array, shape (n_dofs * n_basis, n_dofs * n_basis)
        Covariance of the weights (over all components).
    phase_map : PhaseMap or float
        The time -> phase belief. A bare float is the temporal scaling of the classic
        ``z = alpha t / D_nom`` (kept for compatibility; stored as
        ``PhaseMap.constant(alpha)``).
    n_observed : int
        Number of scalar components it was conditioned on (0 for the prior).
    component_means : array, shape (n_components, n_dofs * n_basis), optional
    component_covs : array, shape (n_groups, n_dofs * n_basis, n_dofs * n_basis), optional
    cov_index : array of int, shape (n_components,), optional
        Which of ``component_covs`` each component uses (default: its own, or the only one).
    """

    mean: FloatArray
    cov: FloatArray
    phase_map: PhaseMap | float
    n_observed: int = 0
    component_means: FloatArray | None = None
    component_covs: FloatArray | None = None
    cov_index: NDArray[np.intp] | None = None

    def __post_init__(self) -> None:
        mean = check_float_array(self.mean, "mean", ndim=1)
        cov = check_float_array(self.cov, "cov", ndim=2)
        n = mean.shape[0]
        if cov.shape != (n, n):
            raise ValueError(f"Expected cov with shape ({n}, {n}), got {cov.shape}")
        object.__setattr__(self, "mean", _frozen(mean))
        object.__setattr__(self, "cov", _frozen(cov))
        pm = self.phase_map
        if not isinstance(pm, PhaseMap):
            pm = PhaseMap.constant(check_scalar(pm, "alpha", 0.0, strict_min=True))
            object.__setattr__(self, "phase_map", pm)
        if self.component_means is None:
            if self.component_covs is not None:
                raise ValueError("Expected component_means together with component_covs")
            return
        means = check_float_array(self.component_means, "component_means", ndim=2)
        covs = check_float_array(self.component_covs, "component_covs", ndim=3)
        if means.shape != (pm.n_components, n) or covs.shape[1:] != (n, n):
            raise ValueError(
                f"Expected component_means with shape ({pm.n_components}, {n}) and "
                f"component_covs (n_groups, {n}, {n}), got {means.shape} and {covs.shape}"
            )
        index = self.cov_index
        if index is None:
            index = np.zeros(pm.n_components, np.intp) if covs.shape[0] == 1 else None
            index = np.arange(pm.n_components) if index is None else index
        index = np.asarray(index, dtype=np.intp)
        if index.shape != (pm.n_components,) or index.min() < 0 or index.max() >= len(covs):
            raise ValueError(
                f"Expected cov_index with shape ({pm.n_components},) indexing "
                f"{len(covs)} covariances"
            )
        object.__setattr__(self, "component_means", _frozen(means))
        object.__setattr__(self, "component_covs", _frozen(covs))
        object.__setattr__(self, "cov_index", index)

    @classmethod
    def mixture(
        cls,
        phase_map: PhaseMap,
        component_means: FloatArray,
        component_covs: FloatArray,
        cov_index: NDArray[np.intp] | None = None,
        n_observed: int = 0,
    ) -> WeightPosterior:
        """A posterior from per-component moments; ``mean`` and ``cov`` are moment-matched."""
        w = phase_map.weights
        index = np.zeros(w.size, np.intp) if cov_index is None else np.asarray(cov_index)
        if cov_index is None and len(component_covs) == w.size:
            index = np.arange(w.size)
        mean = w @ component_means
        dev = component_means - mean
        group_w = np.bincount(index, weights=w, minlength=len(component_covs))
        cov = np.tensordot(group_w, component_covs, axes=1) + (dev.T * w) @ dev
        return cls(
            mean,
            0.5 * (cov + cov.T),
            phase_map,
            n_observed,
            component_means,
            component_covs,
            index,
        )

    @property
    def alpha(self) -> float:
        """Posterior mean of the temporal scaling (the conditioning alpha of a constant map)."""
        pm = self.phase_map
        if pm.duration is None:
            return float(pm.weights @ pm.alphas)
        return pm.alpha()[0]

    def component(self, c: int) -> tuple[FloatArray, FloatArray]:
        """Mean and covariance of the weights in component ``c``."""
        if self.component_means is None:
            return self.mean, self.cov
        return self.component_means[c], self.component_covs[self.cov_index[c]]

    def __repr__(self) -> str:
        kind = "" if self.component_means is None else f", {len(self.component_means)} components"
        return (
            f"WeightPosterior(n_weights={self.mean.shape[0]}, n_observed={self.n_observed}, "
            f"{self.phase_map!r}{kind})"
        )


@dataclass(frozen=True, slots=True)
class TrajectoryDistribution:
    """Per-time-step Gaussian marginals of a predicted trajectory.

    Attributes
    ----------
    t : array, shape (n_steps,)
        Seconds since onset.
    mean : array, shape (n_steps, n_dofs)
    var : array, shape (n_steps, n_dofs)
        Marginal variances of each DoF.
    cov : array, shape (n_steps, n_dofs, n_dofs) or None
        Full covariance between DoFs at each time step, when requested.
    n_human : int
        The first ``n_human`` columns are human DoFs, the rest robot DoFs.
    """

    t: FloatArray
    mean: FloatArray
    var: FloatArray
    n_human: int
    cov: FloatArray | None = None

    def __post_init__(self) -> None:
        for name in ("t", "mean", "var"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))
        if self.cov is not None:
            object.__setattr__(self, "cov", _frozen(self.cov))
        if self.mean.shape != self.var.shape or self.mean.shape[0] != self.t.shape[0]:
            raise ValueError(
                f"Expected mean and var with shape ({self.t.shape[0]}, n_dofs), "
                f"got {self.mean.shape} and {self.var.shape}"
            )

    def __repr__(self) -> str:
        span = f", t={self.t[0]:.4g}..{self.t[-1]:.4g}" if self.t.size else ""
        cov = ", with cov" if self.cov is not None else ""
        return (
            f"TrajectoryDistribution(n_steps={self.t.size}, n_dofs={self.mean.shape[1]}, "
            f"n_human={self.n_human}{span}{cov})"
        )

    @property
    def std(self) -> FloatArray:
        """Marginal standard deviations, array shape (n_steps, n_dofs)."""
        return np.sqrt(np.maximum(self.var, 0.0))

    def band(self, k: float = 2.0) -> tuple[FloatArray, FloatArray]:
        """Lower and upper ``mean -/+ k std`` curves, each shape (n_steps, n_dofs)."""
        return self.mean - k * self.std, self.mean + k * self.std

    def _columns(self, cols: slice, n_human: int) -> TrajectoryDistribution:
        cov = None if self.cov is None else self.cov[:, cols, cols]
        return TrajectoryDistribution(
            self.t, self.mean[:, cols], self.var[:, cols], n_human=n_human, cov=cov
        )

    @property
    def human(self) -> TrajectoryDistribution:
        """The human DoFs only."""
        return self._columns(slice(0, self.n_human), self.n_human)

    @property
    def robot(self) -> TrajectoryDistribution:
        """The robot DoFs only (``n_human`` of the result is 0)."""
        return self._columns(slice(self.n_human, None), 0)

    @staticmethod
    def mixture(
        components: Sequence[TrajectoryDistribution], weights: ArrayLike
    ) -> TrajectoryDistribution:
        """Moment-matched Gaussian of a mixture of trajectory distributions.

        Parameters
        ----------
        components : sequence of TrajectoryDistribution on the same times
        weights : array_like, shape (n_components,)
            Non-negative; normalised here.
        """
        w = np.asarray(weights, dtype=np.float64)
        if w.ndim != 1 or w.shape[0] != len(components) or (w < 0).any() or w.sum() <= 0:
            raise ValueError(
                f"Expected weights with shape ({len(components)},), non-negative and not all "
                f"zero, got {w!r}"
            )
        w = w / w.sum()
        means = np.stack([c.mean for c in components])
        second = np.stack([c.var + c.mean**2 for c in components])
        mean = np.tensordot(w, means, axes=1)
        var = np.tensordot(w, second, axes=1) - mean**2
        cov = None
        if all(c.cov is not None for c in components):
            outer = np.stack([c.cov + c.mean[:, :, None] * c.mean[:, None, :] for c in components])
            cov = np.tensordot(w, outer, axes=1) - mean[:, :, None] * mean[:, None, :]
        return TrajectoryDistribution(
            components[0].t, mean, np.maximum(var, 0.0), components[0].n_human, cov
        )


@dataclass(frozen=True, slots=True)
class InteractionProMP:
    """Joint Gaussian over the basis weights of human and robot DoFs (one task).

    Build it with :meth:`fit`. Weight vectors are stacked DoF by DoF, human blocks first:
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
        n_h = n_human * self.basis.n_basis
        factor = cholesky(0.5 * (cov[:n_h, :n_h] + cov[:n_h, :n_h].T), "human weight covariance")
        object.__setattr__(self, "human_cov_factor", _frozen(factor))
        # w_R | w_H ~ N(mu_R + B (w_H - mu_H), Sigma_RR - B Sigma_HR), B = Sigma_RH Sigma_HH^-1
        gain = np.linalg.solve(factor.T, np.linalg.solve(factor, cov[:n_h, n_h:])).T
        object.__setattr__(self, "robot_gain", _frozen(gain))
        object.__setattr__(
            self, "robot_residual_cov", _frozen(cov[n_h:, n_h:] - gain @ cov[:n_h, n_h:])
        )

    # ------------------------------------------------------------------ fitting
    @classmethod
    def fit(
        cls,
        demos: Sequence[Demonstration],
        n_basis: int = 20,
        *,
        basis_width: float | None = None,
        ridge: float = 1e-6,
        shrinkage: float = 0.02,
        jitter: float = 1e-6,
        obs_noise: float | ArrayLike | str = "auto",
        min_alpha_std: float = 0.01,
        outside: str = "clamp",
        phase: str = "linear",
        align: dict[str, Any] | None = None,
        phases: Sequence[ArrayLike] | None = None,
    ) -> InteractionProMP:
        """Learn the model from demonstrations of different durations (SPEC section 3).

        Each demonstration is regressed on the bases at its own normalised phase
        ``z = t / D_i`` (ridge regression), so no time alignment is needed.

        Parameters
        ----------
        demos : sequence of Demonstration, at least 2, same (n_human, n_robot)
        n_basis : int
            Bases per DoF, N >= 2.
        basis_width : float, optional
            Width ``h`` of the bases (phase units squared); see :class:`GaussianBasis`.
        ridge : float
            Ridge ``lambda`` of the per-demonstration regression.
        shrinkage : float in [0, 1]
            The weight covariance is ``(1 - s) S + s diag(S) + eps I`` with S the sample
            covariance (ddof = 1) of the weight vectors. With M demonstrations S has rank
            at most M - 1, far below (P + Q) N; shrinking towards the diagonal makes it
            full rank while keeping the human-robot correlations (scaled by 1 - s).
        jitter : float
            ``eps`` relative to the mean diagonal of S (plus 1e-12 absolute).
        obs_noise : "auto", float or array_like, shape (n_human,)
            Sensor noise standard deviation of each human DoF (DoF units), added in
            quadrature to the regression residual variance to form ``Sigma_y``. ``"auto"``
            (default): chosen by the held-out evidence of the demonstrations, never below
            3 % of the motion's spread (:mod:`phasefilter.noise`); the choice is kept in
            ``info`` (``sensor_std``, ``noise_scale``). Pass the sensor's known noise when
            you have it.
        min_alpha_std : float
            Floor of the alpha prior's standard deviation, relative to its mean (used when
            all demonstrations have nearly the same duration).
        outside : {"clamp", "extend"}
            Meaning of phases outside [0, 1]; see :class:`GaussianBasis`.
        phase : {"linear", "aligned"}
            ``"linear"`` (default, the paper): demonstration m has the phase ``t / D_m``.
            ``"aligned"``: each demonstration gets its own monotone phase, re-estimated in
            turn with the model until the training log-likelihood stops improving
            (:func:`phasefilter.alignment.align_demonstrations`; its report is in
            ``info["alignment"]``).
        align : dict, optional
            Options of :func:`phasefilter.alignment.align_demonstrations`.
        phases : sequence of array_like, optional
            Each demonstration's own phases, shape (n_steps_m,), increasing from 0 to 1
            (overrides ``phase``).

        Returns
        -------
        InteractionProMP
        """
        demos = check_demonstrations(demos)
        basis = GaussianBasis(check_int(n_basis, "n_basis", minimum=2), basis_width, outside)
        settings = {
            "ridge": check_scalar(ridge, "ridge", minimum=0.0),
            "shrinkage": check_scalar(shrinkage, "shrinkage", minimum=0.0, maximum=1.0),
            "jitter": check_scalar(jitter, "jitter", minimum=0.0),
        }
        min_alpha_std = check_scalar(min_alpha_std, "min_alpha_std", minimum=0.0)
        phase = check_choice(phase, "phase", PHASE_MODES)
        n_human = demos[0].n_human
        auto = isinstance(obs_noise, str)
        if auto and obs_noise != "auto":
            raise ValueError(f"Expected obs_noise 'auto' or a float >= 0, got {obs_noise!r}")
        if not auto:
            sensor = check_noise_std(obs_noise, "obs_noise", n_human)
        _check_human_moves(demos)
        given = phases is not None
        if given:
            phases = check_demo_phases(phases, demos)
        elif phase == "aligned":
            from phasefilter.alignment import align_demonstrations

            alignment = align_demonstrations(
                demos,
                lambda ph: _regression(demos, ph, basis, settings),
                basis=basis,
                **(align or {}),
            )
            phases = list(alignment.phases)
        else:
            phases = [demo.phase for demo in demos]
        fit = _regression(demos, phases, basis, settings)
        extra: dict[str, Any] = {"phase": "given" if given else phase}
        if phase == "aligned" and not given:
            from phasefilter.alignment import TimingProfile

            timing = TimingProfile.from_warps(
                alignment.knots, np.array([d.duration for d in demos])
            )
            extra.update(phase="aligned", alignment=alignment.to_info(), timing=timing.to_info())
        if auto:
            choice = _auto_noise(demos, phases, fit, basis, settings)
            sensor = choice.sensor_std
            extra.update(choice.to_info())
        noise_var = fit.residual_var.copy()
        noise_var[:n_human] += sensor**2
        noise_var = np.maximum(noise_var, 1e-12)

        durations = np.array([demo.duration for demo in demos])
        duration = float(durations.mean())
        alphas = duration / durations
        alpha_mean = float(alphas.mean())
        alpha_std = max(float(alphas.std(ddof=1)), min_alpha_std * alpha_mean, 1e-9)
        info = {
            "n_demos": len(demos),
            **settings,
            "obs_noise": sensor.tolist(),
            "min_alpha_std": min_alpha_std,
            "durations": durations.tolist(),
            **extra,
        }
        info["sensor_std"] = sensor.tolist()
        if auto:
            info["obs_noise"] = "auto"
        return cls(
            basis,
            fit.mean,
            fit.cov,
            noise_var,
            n_human,
            demos[0].n_robot,
            duration,
            alpha_mean,
            alpha_std,
            info,
        )

    def __repr__(self) -> str:
        phase = self.info.get("phase", "linear")
        demos = self.info.get("n_demos")
        return (
            f"InteractionProMP(n_human={self.n_human}, n_robot={self.n_robot}, "
            f"n_basis={self.n_basis}, duration={self.duration:.4g} s, "
            f"alpha={_repr.estimate(self.alpha_mean, self.alpha_std)}, phase={phase!r}"
            + (f", n_demos={demos}" if demos is not None else "")
            + ")"
        )

    def with_sensor_noise(self, sensor_std: float | ArrayLike) -> InteractionProMP:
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
        return InteractionProMP(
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
        """
        means = np.concatenate([means_h, self.robot_mean_given_human(means_h)], axis=1)
        covs = np.stack([self._full_moments(means_h[0], c)[1] for c in covs_h])
        return WeightPosterior.mixture(phase_map, means, covs, cov_index, n_observed)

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
            "info": self.info,
        }
        return arrays, meta

    @classmethod
    def from_arrays(cls, arrays: dict[str, Any], meta: dict[str, Any]) -> InteractionProMP:
        """Inverse of :meth:`to_arrays`."""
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
        )

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Save to a versioned ``.npz`` file (arrays + JSON header, no pickle).

        Returns the path written (``.npz`` appended if missing).
        """
        arrays, meta = self.to_arrays()
        return io.save_archive(path, MODEL_KIND, MODEL_VERSION, arrays, {"model": meta})

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> InteractionProMP:
        """Load a file written by :meth:`save`.

        Raises
        ------
        ValueError
            Truncated, corrupt, wrong-kind or wrong-version file.
        """
        arrays, header = io.load_archive(path, MODEL_KIND, (MODEL_VERSION,))
        io.require_arrays(arrays, ("mean", "cov", "noise_var"), path)
        try:
            return cls.from_arrays(arrays, header["model"])
        except (KeyError, TypeError) as exc:
            raise ValueError(f"Cannot read {path}: incomplete model header ({exc})") from exc


PHASE_MODES = ("linear", "aligned")


@dataclass(frozen=True, slots=True)
class Regression:
    """Per-demonstration weights at given phases and the Gaussian fitted to them.

    Attributes
    ----------
    weights : array, shape (n_demos, n_dofs * n_basis)
    mean : array, shape (n_dofs * n_basis,)
    cov : array, shape (n_dofs * n_basis, n_dofs * n_basis)
        Regularised as :meth:`InteractionProMP.fit` says.
    residual_var : array, shape (n_dofs,)
        Mean squared regression residual of each DoF.
    """

    weights: FloatArray
    mean: FloatArray
    cov: FloatArray
    residual_var: FloatArray


def regularised_cov(weights: FloatArray, shrinkage: float, jitter: float) -> FloatArray:
    """``(1 - s) S + s diag(S) + eps I`` of weight vectors, shape (n_weights, n_weights)."""
    sample_cov = np.cov(weights, rowvar=False, ddof=1)
    eps = jitter * float(np.mean(np.diag(sample_cov))) + 1e-12
    return (
        (1.0 - shrinkage) * sample_cov
        + shrinkage * np.diag(np.diag(sample_cov))
        + eps * np.eye(weights.shape[1])
    )


def _regression(
    demos: Sequence[Demonstration],
    phases: Sequence[FloatArray],
    basis: GaussianBasis,
    settings: dict[str, float],
) -> Regression:
    """Ridge weights of every demonstration at its phases, and their mean and covariance."""
    weights, sq_residual, n_samples = [], np.zeros(demos[0].dofs.shape[1]), 0
    ridge = settings["ridge"] * np.eye(basis.n_basis)
    for demo, z in zip(demos, phases, strict=True):
        psi = basis(z)
        dofs = demo.dofs
        W = np.linalg.solve(psi.T @ psi + ridge, psi.T @ dofs)  # (n_basis, n_dofs)
        sq_residual += ((dofs - psi @ W) ** 2).sum(axis=0)
        n_samples += demo.n_steps
        weights.append(W.T.reshape(-1))
    weights = np.array(weights)
    cov = regularised_cov(weights, settings["shrinkage"], settings["jitter"])
    return Regression(weights, weights.mean(axis=0), cov, sq_residual / n_samples)


def _auto_noise(
    demos: Sequence[Demonstration],
    phases: Sequence[FloatArray],
    fit: Regression,
    basis: GaussianBasis,
    settings: dict[str, float],
) -> noise.NoiseChoice:
    """``obs_noise="auto"``: the held-out evidence's sensor noise, floored (module noise)."""
    n_human = demos[0].n_human
    n_h = n_human * basis.n_basis
    spread = noise.human_spread([d.human for d in demos])
    heldout = None
    if len(demos) >= 3:

        def fit_human(keep: list[int]) -> tuple[FloatArray, FloatArray, FloatArray]:
            w = fit.weights[keep, :n_h]
            cov = regularised_cov(w, settings["shrinkage"], settings["jitter"])
            return w.mean(axis=0), cov, fit.residual_var[:n_human]

        heldout, _ = noise.heldout_noise_scale(
            [d.human for d in demos], phases, fit_human, basis, spread
        )
    scale = max(heldout or 0.0, noise.NOISE_FLOOR)
    return noise.NoiseChoice(scale * spread, scale, heldout, spread)


def _check_human_moves(demos: Sequence[Demonstration]) -> None:
    """Refuse demonstrations in which every human DoF is constant (nothing to observe)."""
    values = np.concatenate([demo.human for demo in demos])
    span = values.max(axis=0) - values.min(axis=0)
    if (span <= 1e-12 * (1.0 + np.abs(values).max(axis=0))).all():
        raise ValueError(
            "Expected demonstrations in which some human DoF moves, got every human DoF "
            "constant (zero variance): nothing to recognise the task or phase from"
        )


def check_demo_phases(phases: Any, demos: Sequence[Demonstration]) -> list[FloatArray]:
    """Check one increasing phase array in [0, 1] per demonstration, of its length."""
    if not isinstance(phases, Sequence) or len(phases) != len(demos):
        raise ValueError(f"Expected phases as a sequence of {len(demos)} arrays, one per demo")
    out = []
    for m, (z, demo) in enumerate(zip(phases, demos, strict=True)):
        z = check_float_array(z, f"phases[{m}]", ndim=1)
        if z.shape != (demo.n_steps,) or (np.diff(z) < 0).any() or z.min() < 0 or z.max() > 1:
            raise ValueError(
                f"Expected phases[{m}] with shape ({demo.n_steps},), non-decreasing in [0, 1]"
            )
        out.append(z)
    return out


def trajectory_from_weights(
    psi: FloatArray,
    mean: FloatArray,
    cov: FloatArray,
    n_human: int,
    noise_var: FloatArray | None,
    full_cov: bool,
    t: FloatArray,
) -> TrajectoryDistribution:
    """Map a weight Gaussian through the bases.

    Parameters
    ----------
    psi : array, shape (n_steps, n_basis)
    mean : array, shape (n_dofs * n_basis,)
    cov : array, shape (n_dofs * n_basis, n_dofs * n_basis)
    n_human : int
    noise_var : array, shape (n_dofs,) or None
    full_cov : bool
    t : array, shape (n_steps,)
    """
    n_basis = psi.shape[1]
    n_dofs = mean.shape[0] // n_basis
    mu = psi @ mean.reshape(n_dofs, n_basis).T
    blocks = cov.reshape(n_dofs, n_basis, n_dofs, n_basis)
    diag_blocks = blocks[np.arange(n_dofs), :, np.arange(n_dofs), :]  # (n_dofs, N, N)
    var = ((psi @ diag_blocks) * psi).sum(axis=-1).T  # psi_t^T Sigma_dd psi_t
    full = None
    if full_cov:
        full = np.einsum("tn,dnem,tm->tde", psi, blocks, psi, optimize=True)
        full = 0.5 * (full + full.transpose(0, 2, 1))
    if noise_var is not None:
        var = var + noise_var
        if full is not None:
            full = full + np.diag(noise_var)
    return TrajectoryDistribution(t, mu, np.maximum(var, 0.0), n_human, full)
