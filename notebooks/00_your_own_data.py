# %% [markdown]
# # Your own data: arrays in, task and robot trajectory out
#
# A demonstration is one trial of one task: times `t` in seconds from the onset of the human
# movement, the observed human DoFs (here a wrist's XYZ in metres) and the robot DoFs
# (here 7 joint angles in radians) at those times. Here we make up two tasks from simple
# curves; replace `trial()` with your recordings.

# %%
import matplotlib.pyplot as plt
import numpy as np

import phasefilter as pf
from phasefilter.plotting import plot_bands

rng = np.random.default_rng(1)


def trial(kind: int, duration: float) -> pf.Demonstration:
    """A stand-in recording: a reach whose sideways part and joint goal depend on the task."""
    t = np.linspace(0.0, duration, 100)
    s = np.sin(np.pi * t / duration / 2) ** 2  # progress 0 -> 1
    goal = np.array([0.4, 0.1 * kind, 0.2]) + rng.normal(0, 0.03, 3)  # where this person goes
    wrist = np.outer(s, goal) + rng.normal(0, 0.002, (100, 3))
    joints = np.outer(s, np.linspace(0.2, 1.0 + kind, 7) + 2.0 * (goal[0] - 0.4))
    return pf.Demonstration(t, wrist, joints)


demos = {
    "reach": [trial(0, d) for d in rng.uniform(2.0, 3.0, 8)],
    "lift": [trial(1, d) for d in rng.uniform(2.0, 3.0, 8)],
}
library = pf.TaskLibrary.fit(demos)  # no noise argument: chosen from the data
print(library["lift"])
print("sensor noise chosen:", f"{1000 * library['lift'].info['sensor_std'][0]:.1f} mm")

# %% [markdown]
# ## A new person, 40 % of the way, every fourth sample
# `alpha` is the speed relative to the demonstrations' mean duration: the phase at time `t`
# is `alpha t / D_nom`.

# %%
new = trial(1, 2.4)
seen = np.arange(0, 40, 4)
rec = library.recognize(new.t[seen], new.human[seen])
post = rec.alpha_posterior("lift")
true_alpha = library["lift"].duration / new.duration
print(rec)
print(f"alpha {pf.Estimate(post.mean, post.std)} (true {true_alpha:.3f})")

# %%
prediction = rec.predict(new.t, "lift", average=True)  # human and robot DoFs
axes = plot_bands(prediction, truth=new, part="robot")
for ax in np.ravel(axes):
    ax.axvline(new.t[seen[-1]], color="gray", ls="--", lw=1)
plt.suptitle("predicted robot joints (mean ± 2 std), truth in black; dashed: last sample")
plt.tight_layout()
