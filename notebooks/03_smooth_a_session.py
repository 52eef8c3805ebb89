# %% [markdown]
# # Smoothing a recorded session
#
# While the person moves, the robot only has the past. Afterwards every sample can inform
# every other: the factor-graph smoother (GTSAM) revisits a recorded session and gives the
# task, the phase over the whole session with its band, and the robot trajectory that should
# have been executed. Here we record a session with an online filter, save it, smooth it and
# compare with what the filter knew at the time.

# %%
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import phasefilter as pf
from phasefilter.inference.smoother import FixedLagSmoother, smooth
from phasefilter.plotting import plot_smoothing
from phasefilter.sim.human import random_time_warp
from phasefilter.sim.observe import MocapModel
from phasefilter.sim.synthetic import make_toy_dataset, toy_trial

rng = np.random.default_rng(4)
library = pf.TaskLibrary.fit(make_toy_dataset(rng), obs_noise=0.005)
warp = random_time_warp(rng, strength=0.6)  # the speed changes within the movement
trial = toy_trial("plate_handover", rng, warp=warp)
t = trial.t[::2]  # 25 Hz
y = MocapModel().observe(t, trial.human[::2], rng)  # 5 mm noise, dropouts, occlusions
z_true = warp(t / trial.duration)

# %% [markdown]
# ## Record with the online filter
# `record=True` keeps every sample; the history becomes a `Session` (here with the robot's
# joints attached for comparison) that can be saved as `.npz` or CSV.

# %%
online = pf.OnlineFilter(library, "kalman", record=True)
for ti, yi in zip(t, y, strict=True):
    online.update(ti, yi)
recorded = online.history().to_session(subject="tutorial")
session = pf.Session(recorded.t, recorded.y, recorded.metadata, trial.robot[::2])
folder = Path(tempfile.mkdtemp())
session.to_csv(folder / "session.csv")
print(pf.Session.from_csv(folder / "session.csv"))
print((folder / "session.csv").read_text().splitlines()[1][:80], "...")

# %% [markdown]
# ## Smooth it
# Batch smoothing runs Levenberg-Marquardt over the whole session for every task, started
# from the forward Kalman filter, and compares tasks by their Laplace-approximate evidence.

# %%
result = smooth(library, session)
print(result)
filtered = pf.filter_session(library, session, "kalman")
fig = plot_smoothing(result, filtered)
plt.show()

# %% [markdown]
# ## How much better than the online belief?

# %%
k = library.index(result.task)
z, z_std = result.phase(session.t)
rmse_smooth = np.sqrt(np.mean((z - z_true) ** 2))
rmse_online = np.sqrt(np.mean((filtered.phase_mean[:, k] - z_true) ** 2))
inside = np.mean(np.abs(z - z_true) <= 2 * z_std)
print(f"phase RMSE: smoothed {rmse_smooth:.4f}, online (causal) {rmse_online:.4f}")
print(f"true phase inside the smoothed +-2 std at {100 * inside:.0f} % of the samples")
robot = result.predict(session.t).robot.mean
print(f"robot RMS error over the session: {np.sqrt(np.mean((robot - session.robot) ** 2)):.4f} rad")

# %% [markdown]
# ## The same posterior without gtsam, and a plain RTS pass
# `method="iterated"` reaches the same MAP and bands by Gauss-Newton, each step a Kalman filter
# and a Rauch-Tung-Striebel pass (no gtsam needed). A Kalman run also keeps what an RTS pass
# needs: `FilterResult.rts(k)` smooths its linearisation without iterating, which is cheaper
# but stays with the filter's linearisation points.

# %%
iterated = smooth(library, filtered, "iterated")
z_it, _ = iterated.phase(session.t)
rts_mean, _ = filtered.rts(k)
print(f"largest phase difference, iterated vs gtsam: {np.abs(z_it - z).max():.1e}")
rmse_rts = np.sqrt(np.mean((np.clip(rts_mean[:, 0], 0, 1) - z_true) ** 2))
print(f"phase RMSE of one RTS pass over the Kalman run: {rmse_rts:.4f}")

# %% [markdown]
# ## Fixed-lag: revise the recent past online
# `FixedLagSmoother` has the same `update(t, y)` as `OnlineFilter`; after each sample its
# `window()` holds the revised phase of the last `lag` seconds.

# %%
lagged = FixedLagSmoother(pf.TaskLibrary({result.task: library[result.task]}), lag=0.5)
for ti, yi in zip(session.t[:40], session.y[:40], strict=True):
    belief = lagged.update(ti, yi)
t_win, z_win, z_win_std = lagged.window()
plt.figure(figsize=(6, 2.5))
plt.fill_between(t_win, z_win - 2 * z_win_std, z_win + 2 * z_win_std, alpha=0.3)
plt.plot(t_win, z_win, label="fixed-lag window")
plt.plot(session.t[:40], filtered.phase_mean[:40, k], "r", lw=1, label="online filter")
plt.plot(session.t[:40], z_true[:40], "k--", lw=1, label="truth")
plt.xlabel("time since onset [s]")
plt.ylabel("phase")
plt.legend(fontsize=7)
plt.show()
print(f"phase now: {belief.phase()} (the fixed-lag belief at its latest sample)")
