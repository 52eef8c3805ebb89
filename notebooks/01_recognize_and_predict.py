# %% [markdown]
# # Recognise a task and predict the robot from a quarter of a movement
#
# Open `01_recognize_and_predict.ipynb` beside this file (`make notebooks` starts JupyterLab),
# or run this source as a script; `python notebooks/build.py` rebuilds the notebook from it.
# The test suite executes it, so every cell here works.
#
# We generate seeded demonstrations of three assembly tasks, fit one Interaction ProMP per
# task, watch the first 25 % of an unseen trial, and ask: which task, how fast, and what
# should the robot do?

# %%
import matplotlib.pyplot as plt
import numpy as np

import phasefilter as pf
from phasefilter.plotting import plot_alpha_posterior, plot_bands
from phasefilter.sim.synthetic import make_toy_dataset, toy_trial

rng = np.random.default_rng(0)
demos = make_toy_dataset(rng)  # {task name: [Demonstration, ...]}
library = pf.TaskLibrary.fit(demos, obs_noise=0.005)  # 5 mm motion-capture noise
print(library, {name: len(d) for name, d in demos.items()})

# %% [markdown]
# ## Sparse, noisy, partly occluded observations
# Every third sample of the first quarter, with some components missing (NaN).

# %%
trial = toy_trial("hold_screwdriver", rng)
seen = np.arange(0, trial.n_steps // 4, 3)
t_obs = trial.t[seen]
y_obs = trial.human[seen] + rng.normal(0.0, 0.005, (seen.size, 3))
y_obs[rng.random(y_obs.shape) < 0.2] = np.nan

rec = library.recognize(t_obs, y_obs, n_alpha=25)
print("most probable task:", rec.task)
print({name: round(p, 3) for name, p in rec.probabilities.items()})
true_alpha = library[rec.task].duration / trial.duration
print(f"alpha* = {rec.map_alpha[rec.task]:.3f}, true alpha = {true_alpha:.3f}")

# %% [markdown]
# ## The alpha posterior and the predicted robot trajectory

# %%
post = rec.alpha_posterior()
plot_alpha_posterior(post.alphas, post.prob, true_alpha)
dist = rec.predict(trial.t, average=True)  # averaged over the alpha posterior
axes = plot_bands(dist, trial, part="robot", labels=[f"joint {j + 1}" for j in range(7)])
plt.tight_layout()
final_error = np.degrees(np.sqrt(np.mean((dist.robot.mean[-1] - trial.robot[-1]) ** 2)))
print(f"final robot joint error: {final_error:.1f} deg RMS")
assert rec.task == "hold_screwdriver"

# %% [markdown]
# ## The alpha posterior as samples arrive, and the time-aligned baseline
# With more of the movement seen the posterior over the speed narrows. The paper's previous
# method, a ProMP on time-aligned (DTW) demonstrations, can only be conditioned once the
# movement is over (phase 1 is then known): it is the baseline the early prediction races.

# %%
fig, ax = plt.subplots(figsize=(6, 2.8))
for fraction in (0.1, 0.25, 0.5):
    k = np.arange(0, int(fraction * trial.n_steps), 3)
    y_k = trial.human[k] + rng.normal(0.0, 0.005, (k.size, 3))
    post_k = library.recognize(trial.t[k], y_k).alpha_posterior("hold_screwdriver")
    ax.plot(post_k.alphas, post_k.prob, "o-", ms=3, label=f"{fraction:.0%} seen")
ax.axvline(true_alpha, color="k", ls="--", lw=1, label="true alpha")
ax.set_xlabel("alpha (temporal scaling)")
ax.set_ylabel("posterior")
ax.legend(fontsize=7)
plt.tight_layout()

aligned = pf.TimeAlignedProMP.fit(demos["hold_screwdriver"], obs_noise=0.005)
end = aligned.predict(trial.t, aligned.condition(trial.t[-1:], trial.human[-1:])).robot
aligned_error = np.degrees(np.sqrt(np.mean((end.mean[-1] - trial.robot[-1]) ** 2)))
print(f"time-aligned baseline, conditioned at the end: {aligned_error:.1f} deg RMS")
