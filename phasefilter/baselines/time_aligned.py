"""Time-aligned baseline: DTW-aligned demonstrations, conditioned at the movement's end.

This is the paper's previous method (SPEC section 7). The demonstrations are warped onto a
reference (the one of median duration) with dynamic time warping on the human DoFs
(``dtaidistance``); an Interaction ProMP is fitted on the aligned copies. At run time the
phase is known only once the human movement has ended: the last observed sample is taken
as phase 1, and its time fixes the duration.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from phasefilter._core.validation import check_observations
from phasefilter.model.demonstration import Demonstration, check_demonstrations
from phasefilter.model.posterior import TrajectoryDistribution, WeightPosterior
from phasefilter.training.models import InteractionProMP


def dtw_align(reference: Demonstration, demo: Demonstration) -> Demonstration:
    """Warp ``demo`` onto the time axis of ``reference`` by DTW on the human DoFs.

    Each reference sample takes the mean of the demo samples the warping path maps to it.

    Returns
    -------
    Demonstration with ``reference.t`` as its times.
    """
    from dtaidistance import dtw_ndim

    path = np.array(
        dtw_ndim.warping_path(
            np.array(reference.human, order="C"), np.array(demo.human, order="C"), use_c=True
        )
    )
    counts = np.bincount(path[:, 0], minlength=reference.n_steps)[:, None]
    dofs = demo.dofs
    aligned = np.zeros((reference.n_steps, dofs.shape[1]))
    np.add.at(aligned, path[:, 0], dofs[path[:, 1]])
    aligned /= counts
    return Demonstration(reference.t, aligned[:, : demo.n_human], aligned[:, demo.n_human :])


@dataclass(frozen=True, slots=True)
class TimeAlignedProMP:
    """Interaction ProMP over DTW-aligned demonstrations, conditioned at the movement's end.

    Attributes
    ----------
    promp : InteractionProMP
        Fitted on the aligned demonstrations (nominal duration = the reference's).
    """

    promp: InteractionProMP

    @classmethod
    def fit(
        cls, demos: Sequence[Demonstration], n_basis: int = 20, **fit_kwargs: Any
    ) -> TimeAlignedProMP:
        """Align ``demos`` to the one of median duration and fit the ProMP.

        ``fit_kwargs`` go to :meth:`InteractionProMP.fit`.
        """
        demos = check_demonstrations(demos)
        durations = np.array([demo.duration for demo in demos])
        reference = demos[int(np.argsort(durations)[len(demos) // 2])]
        aligned = [dtw_align(reference, demo) for demo in demos]
        return cls(InteractionProMP.fit(aligned, n_basis, **fit_kwargs))

    def __repr__(self) -> str:
        return f"TimeAlignedProMP({self.promp!r})"

    @property
    def n_human(self) -> int:
        """Number of human DoFs P."""
        return self.promp.n_human

    def condition(self, t_obs: ArrayLike, y_obs: ArrayLike) -> WeightPosterior:
        """Condition on the last observed sample only, taken as the end of the movement.

        Parameters
        ----------
        t_obs : array_like, shape (n_obs,)
        y_obs : array_like, shape (n_obs, n_human), NaN = occluded

        Returns
        -------
        WeightPosterior
            With ``alpha = D_ref / t_end`` so that the last sample sits at phase 1. With
            nothing observed, the prior.
        """
        t, y = check_observations(t_obs, y_obs, self.promp.n_human)
        seen = np.flatnonzero(~np.isnan(y).all(axis=1))
        if seen.size == 0:
            return self.promp.prior
        last = seen[np.argmax(t[seen])]
        if t[last] <= 0:
            raise ValueError(f"Expected the last observed time > 0, got {t[last]}")
        alpha = self.promp.duration / t[last]
        return self.promp.condition(t[last : last + 1], y[last : last + 1], alpha)

    def predict(
        self,
        t: ArrayLike,
        posterior: WeightPosterior | None = None,
        alpha: float | None = None,
        **kwargs: Any,
    ) -> TrajectoryDistribution:
        """Same interface as :meth:`InteractionProMP.predict`."""
        return self.promp.predict(t, posterior, alpha, **kwargs)
