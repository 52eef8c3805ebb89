# %% [markdown]
# # The simulated arm: act while the person still moves
#
# A KUKA iiwa (pybullet, `pip install "phasefilter[sim]"`) hands a part to a simulated
# person. The online filter watches the wrist through motion capture (5 mm noise, dropouts,
# occlusions); once the belief is confident the arm follows the predicted trajectory. The
# baseline waits for the end of the human movement.

# %%
import matplotlib.pyplot as plt
import numpy as np

from phasefilter.plotting import plot_timeline
from phasefilter.sim.arm import ArmSimulator
from phasefilter.sim.assembly import assembly_trial, make_assembly_dataset
from phasefilter.sim.render import frames_of
from phasefilter.sim.scenario import LoopConfig, run_phase_policy
from phasefilter.training.models import TaskLibrary

with ArmSimulator() as sim:
    data = make_assembly_dataset(0, sim=sim)  # seeded demonstrations of three tasks
    library = TaskLibrary.fit(data, obs_noise=0.005)
    rng = np.random.default_rng(7)
    trial = assembly_trial(sim, "screw_handover", rng)  # an unseen person
    result = run_phase_policy(
        sim, library, trial, "screw_handover", rng, LoopConfig(record_frames=4)
    )
    images = frames_of(sim, result, 4)
print(
    f"recognised {result.task}; arm starts at {result.reaction_time:.2f} s, the person "
    f"finishes at {result.human_duration:.2f} s, handover at {result.handover_time:.2f} s"
)

# %%
picks = np.linspace(0, len(images) - 1, 4).round().astype(int)
fig, axes = plt.subplots(1, 4, figsize=(12, 3))
for ax, i in zip(axes, picks, strict=True):
    ax.imshow(images[i])
    ax.set_axis_off()
plt.tight_layout()

# %%
axes = plot_timeline(
    result.t,
    result.probabilities,
    result.names,
    result.phase,
    {"arm starts": result.reaction_time, "handover": result.handover_time},
)
axes[0].set_title("belief while the person moves")
plt.tight_layout()
