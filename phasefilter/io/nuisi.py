"""The NuiSI v2 human-human interaction data set (repacked, docs/data.md) as demonstrations."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from phasefilter.model.demonstration import Demonstration

#: Columns of NuiSI v2's ``frames`` (docs/data.md): collar, shoulder, elbow, wrist of each agent.
NUISI_JOINTS = ("collar", "shoulder", "elbow", "wrist")


def load_nuisi(
    path: str | os.PathLike[str],
    observed: str = "agent1",
    human_joints: Sequence[str] = ("wrist",),
) -> tuple[list[Demonstration], NDArray[np.int64], NDArray[np.str_], list[str]]:
    """NuiSI v2 (repacked, docs/data.md) as demonstrations of one role assignment.

    Parameters
    ----------
    path : path-like
        The repacked ``nuisi_v2.npz``.
    observed : {"agent1", "agent2"}
        The agent whose joints are the observed human DoFs; the partner's whole arm (collar,
        shoulder, elbow, wrist: 12 columns) is the "robot".
    human_joints : sequence of str
        Which of the observed agent's joints are the human DoFs (3 columns each).

    Returns
    -------
    demos : list of Demonstration
        One per recording, times from the first frame at the recording's frame rate.
    labels : array of int, shape (n_recordings,)
    split : array of str, shape (n_recordings,)
        The dataset authors' "train" / "test" split.
    class_names : list of str
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(
            f"NuiSI v2 not found at {path}; see docs/data.md for where to get it and its layout"
        )
    if observed not in ("agent1", "agent2"):
        raise ValueError(f"Expected observed 'agent1' or 'agent2', got {observed!r}")
    unknown = [j for j in human_joints if j not in NUISI_JOINTS]
    if unknown or not human_joints:
        raise ValueError(f"Expected human_joints from {NUISI_JOINTS}, got {list(human_joints)}")
    with np.load(path, allow_pickle=False) as data:
        frames, offsets = data["frames"], data["offsets"]
        labels, split = data["labels"], data["split"]
        names = [str(n) for n in data["class_names"]]
        rate = float(data["frame_rate_hz"])
    own, partner = (0, 12) if observed == "agent1" else (12, 0)
    human_cols = [own + 3 * NUISI_JOINTS.index(j) + a for j in human_joints for a in range(3)]
    demos = []
    for i in range(labels.size):
        seg = frames[offsets[i] : offsets[i + 1]]
        t = np.arange(seg.shape[0]) / rate
        demos.append(Demonstration(t, seg[:, human_cols], seg[:, partner : partner + 12]))
    return demos, labels, split, names
