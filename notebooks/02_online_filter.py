# %% [markdown]
# # The online filter: feed samples as they arrive
#
# A robot's control loop receives one motion-capture sample at a time. `OnlineFilter`
# takes each sample in well under a couple of milliseconds and returns a frozen `Belief`:
# which task, how sure, how fast and how far along. Here we stream a trial whose speed
# changes within the movement through every registered estimator and compare them: the
# default `"mixture"` (a Gaussian sum over speed and onset hypotheses), the paper's grid of
# alpha hypotheses and the joint Kalman filter, which the mixture contains as limits.

# %%
import matplotlib.pyplot as plt
import numpy as np

import phasefilter as pf
from phasefilter.inference import estimator_names
from phasefilter.plotting import plot_timeline
from phasefilter.sim.human import random_time_warp
from phasefilter.sim.synthetic import make_toy_dataset, toy_trial

rng = np.random.default_rng(3)
library = pf.TaskLibrary.fit(make_toy_dataset(rng), obs_noise=0.005)
warp = random_time_warp(rng, strength=0.7)  # the person speeds up, then slows down
trial = toy_trial("screw_handover", rng, warp=warp)
y = trial.human + rng.normal(0.0, 0.005, trial.human.shape)
y[rng.random(y.shape) < 0.15] = np.nan  # occlusions: NaN marks what was not seen

# %%
filters = {m: pf.OnlineFilter(library, method=m, record=True) for m in estimator_names()}
for t, sample in zip(trial.t, y, strict=True):
    for online in filters.values():
        belief = online.update(t, sample)
for method, online in filters.items():
    b = online.belief
    print(
        f"{method:>6}: {b.task} p={b.probabilities[b.task]:.3f} "
        f"phase={b.phase()} after {b.n_samples} samples"
    )

# %% [markdown]
# ## Phase over time against the truth
# The grid method assumes one constant speed per movement; the Kalman filter's phase rate
# follows the change, and so do the mixture's components with a drifting rate.

# %%
fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
for method, online in filters.items():
    hist = online.history()
    k = hist.names.index("screw_handover")
    axes[2].plot(hist.t, hist.phase[:, k], label=method)
axes[2].plot(trial.t, warp(trial.t / trial.duration), "k--", label="true phase")
axes[2].set_ylabel("phase")
axes[2].legend(fontsize=7)
hist = filters["kalman"].history()
plot_timeline(hist.t, hist.probabilities, hist.names, axes=axes[:1])
axes[0].set_title("kalman: task probabilities")
q = filters["kalman"].predict_robot_mean(trial.t)
axes[1].plot(trial.t, trial.robot, "k", lw=0.8)
axes[1].plot(trial.t, q, lw=1.2)
axes[1].set_ylabel("robot joints [rad]")
axes[2].set_xlabel("time since onset [s]")
plt.tight_layout()
half = trial.n_steps // 2
errors = {
    m: abs(o.history().phase[half, 1] - warp(trial.t[half] / trial.duration))
    for m, o in filters.items()
}
print("phase error at half time:", ", ".join(f"{m} {e:.3f}" for m, e in errors.items()))
assert filters["kalman"].belief.task == "screw_handover"
assert errors["kalman"] < errors["grid"]
