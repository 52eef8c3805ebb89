# %% [markdown]
# # Real recorded interactions: NuiSI v2
#
# Two people wave, shake hands or fist-bump; a skeleton tracker records both arms at
# 29.5 Hz. We treat one person's wrist as the observed human and the partner's arm as the
# "robot" whose motion we predict. The data are not part of this repository (see
# `docs/data.md` for where to get them); without the file this notebook says so and stops.

# %%
import os
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import phasefilter as pf
from phasefilter.io.nuisi import load_nuisi
from phasefilter.plotting import plot_alpha_posterior

# the repacked file: $NUISI_V2, or the layout beside this repository's checkout
candidates = [os.environ.get("NUISI_V2", ""), "../../shared/data/nuisi_v2/nuisi_v2.npz"]
DATA = next((Path(p) for p in candidates if p and Path(p).exists()), None)
SKIP_REASON = None if DATA else "NuiSI v2 not found: set NUISI_V2 to the repacked file"
print(SKIP_REASON or f"reading {DATA.name}")

# %% [markdown]
# ## Fit on the authors' training split, with the library defaults
# No noise argument: the sensor noise is chosen from the recordings (held-out evidence).

# %%
if DATA:
    demos, labels, split, names = load_nuisi(DATA, observed="agent1")
    train = {
        n: [d for d, lab, s in zip(demos, labels, split, strict=True) if lab == c and s == "train"]
        for c, n in enumerate(names)
    }
    library = pf.TaskLibrary.fit(train)
    noise_cm = 100 * library[names[0]].info["sensor_std"][0]
    print(f"{len(names)} tasks, sensor noise chosen: {noise_cm:.1f} cm")

# %% [markdown]
# ## Half of a handshake, every third frame
# Which interaction is it, how fast, and where will the partner's wrist go?

# %%
if DATA:
    i = next(k for k in range(len(demos)) if split[k] == "test" and names[labels[k]] == "handshake")
    test = demos[i]
    seen = np.flatnonzero(test.t <= 0.5 * test.duration)[::3]
    rec = library.recognize(test.t[seen], test.human[seen])
    true_alpha = library["handshake"].duration / test.duration
    post = rec.alpha_posterior("handshake")
    print(f"recognised {rec.task} (p = {rec.probabilities[rec.task]:.3f})")
    print(f"alpha {post.mean:.3f} ± {post.std:.3f}, true {true_alpha:.3f}")
    pred = rec.predict(test.t, "handshake", average=True).robot
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.2))
    for a, axis in enumerate("xyz"):
        col = 9 + a  # the partner's wrist
        lo, hi = pred.band(2.0)
        axes[0].fill_between(test.t, lo[:, col], hi[:, col], alpha=0.2, color=f"C{a}")
        axes[0].plot(test.t, pred.mean[:, col], color=f"C{a}", label=f"predicted {axis}")
        axes[0].plot(test.t, test.robot[:, col], "k", lw=0.8)
    axes[0].axvline(test.t[seen[-1]], color="gray", ls="--", label="last sample seen")
    axes[0].set_xlabel("time [s]")
    axes[0].set_ylabel("partner wrist [m]")
    axes[0].legend(fontsize=7)
    plot_alpha_posterior(post.alphas, post.prob, true_alpha, ax=axes[1])
    plt.tight_layout()
    rest = test.t > test.t[seen[-1]]
    err = pred.mean[rest, 9:12] - test.robot[rest, 9:12]
    print(f"partner-wrist RMSE over the rest: {100 * np.sqrt((err**2).sum(1).mean()):.1f} cm")

# %% [markdown]
# The task is right, and the alpha posterior is wide. A tracker's residuals stay correlated
# over several frames, so every third frame carries less timing evidence than independent
# noise would; the library's default (`noise_time="auto"`, chosen from the demonstrations'
# own held-out timing) weighs each sample accordingly, and the truth lies within two stds.
# With `noise_time=0` (the paper's independent samples) this same recording gives a
# posterior four times narrower that misses the truth by almost five stds. The README's
# NuiSI section measures both over all test recordings (`python -m experiments.nuisi`): the
# honest timing costs about a centimetre of wrist error there, and the averaged prediction
# above (`average=True`) is the safer one to drive a robot with.
