"""Repack the NuiSI v2 trajectories into the plain arrays the experiments read (docs/data.md).

Get ``traj_data.npz`` from the public repository souljaboy764/nuisi_dataset (commit
26ae5b802c5f3d1799623decc95b0c0dbb5b5078; GNU AGPL-3.0: keep its licence with the data),
then run::

    python experiments/data/repack_nuisi.py traj_data.npz -o nuisi_v2.npz

The original holds ``train_data`` / ``test_data`` (object arrays: one (n_frames, 72) array per
recording: 12 tracked joints x 3 coordinates for each of the two people, as the dataset's
``preproc.py`` writes them, each person in their own torso frame) and ``train_labels`` /
``test_labels`` (0..3: waving, handshake, rocket fist bump, parachute fist bump). Object
arrays need pickle to load, so this script (and only this one) loads with
``allow_pickle=True``: run it on the file from that repository only. The output keeps each
person's right arm (collar, shoulder, elbow, wrist: the last 4 of the 12 joints) and needs
no pickle. Checked against the repacked copy the experiments use: the recording lengths and
their order match that repository's ``preproc.py``, and each person's collar is at the
origin in the first frame.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

CLASS_NAMES = ("waving", "handshake", "rocket_fistbump", "parachute_fistbump")
JOINTS = ("collar", "shoulder", "elbow", "wrist")
FRAME_RATE_HZ = 29.5
N_TRACKED = 12  # joints per person in the original
RIGHT_ARM = slice(8 * 3, 12 * 3)  # the last 4 tracked joints of one person, xyz each


def repack(source: dict) -> dict[str, np.ndarray]:
    """The arrays of the repacked file from the original's arrays (see the module doc)."""
    recordings, labels, split = [], [], []
    for part in ("train", "test"):
        for seq, label in zip(source[f"{part}_data"], source[f"{part}_labels"], strict=True):
            seq = np.asarray(seq, dtype=np.float64)
            if seq.ndim != 2 or seq.shape[1] != 2 * N_TRACKED * 3:
                raise ValueError(
                    f"Expected each recording with shape (n_frames, {2 * N_TRACKED * 3}), "
                    f"got {seq.shape}"
                )
            person = N_TRACKED * 3
            arms = [seq[:, RIGHT_ARM], seq[:, person:][:, RIGHT_ARM]]
            recordings.append(np.hstack(arms))
            labels.append(int(label))
            split.append(part)
    lengths = [r.shape[0] for r in recordings]
    columns = [f"agent{a}_{j}_{c}" for a in (1, 2) for j in JOINTS for c in "xyz"]
    return {
        "frames": np.vstack(recordings),
        "offsets": np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
        "labels": np.array(labels, dtype=np.int64),
        "split": np.array(split),
        "class_names": np.array(CLASS_NAMES),
        "columns": np.array(columns),
        "frame_rate_hz": np.array(FRAME_RATE_HZ),
    }


def main(argv: list[str] | None = None) -> Path:
    """Read the original, write the repacked file; returns its path."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("source", type=Path, help="traj_data.npz from the dataset repository")
    parser.add_argument("-o", "--out", type=Path, default=Path("nuisi_v2.npz"))
    args = parser.parse_args(argv)
    with np.load(args.source, allow_pickle=True) as data:  # object arrays: see the module doc
        arrays = repack({k: data[k] for k in data.files})
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez(args.out, **arrays)
    n = arrays["labels"].size
    print(f"wrote {args.out}: {n} recordings, {arrays['frames'].shape[0]} frames")
    return args.out


if __name__ == "__main__":
    main()
