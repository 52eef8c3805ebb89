"""Closed loop: a person moves, the filter watches, the arm acts.

:func:`run_phase_policy` feeds each motion-capture sample to an :class:`OnlineFilter` as it
arrives and, once the belief is confident, lets the arm follow the predicted robot mean
(time-scaled by the estimated speed), re-planned at every control step. :func:`run_wait_policy`
is the baseline: wait for the end of the human movement, condition the time-aligned (DTW)
model on all samples, then replay its robot trajectory or go straight to its final pose.
Every motion goes through a :class:`phasefilter.sim.limits.JointFollower`, so all policies
respect the same joint speed and acceleration limits.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from phasefilter._core.types import FloatArray
from phasefilter._core.validation import check_choice, check_int, check_scalar
from phasefilter.baselines.time_aligned import TimeAlignedProMP
from phasefilter.inference import DEFAULT_METHOD, estimator_names
from phasefilter.inference.online import OnlineFilter
from phasefilter.model.demonstration import Demonstration
from phasefilter.sim.arm import ArmSimulator
from phasefilter.sim.limits import JointFollower, JointLimits
from phasefilter.sim.observe import MocapModel
from phasefilter.training.models import TaskLibrary

#: How the waiting baseline moves once the person has stopped.
WAIT_MOTIONS = ("replay", "direct")


@dataclass(frozen=True, slots=True)
class LoopConfig:
    """Settings of the closed loop.

    Attributes
    ----------
    method : str
        Online estimator of the phase policy (a registered name: "grid", "kalman",
        "mixture"; default :data:`phasefilter.inference.DEFAULT_METHOD`).
    p_threshold : float
        Start moving once the most probable task has at least this probability ...
    phase_rel_std_threshold : float
        ... and its phase is known to this relative width (std / mean of the phase; for the
        grid this is the relative uncertainty of the speed, alpha's std / mean) ...
    min_samples : int
        ... and at least this many samples have arrived.
    limits : JointLimits, optional
        Joint speed and acceleration limits of every motion, of every policy (default the
        simulator's: the iiwa data sheet, :mod:`phasefilter.sim.limits`).
    max_joint_speed : float, optional
        An extra cap on every joint's speed (rad/s), e.g. a collaborative speed reduction.
    control_rate : float
        Control and observation rate (Hz).
    reach_tol_deg : float
        The handover pose counts as reached when the RMS joint distance to the final
        predicted pose is below this (degrees).
    settle_time : float
        How long after the end of the human movement the loop may run on (s).
    n_alpha : int, optional
        Alpha grid size of the grid method (default the estimator's).
    record_frames : int
        Render every n-th control step (0: no frames).
    frame_size : (int, int)
        Width and height of rendered frames (pixels).
    """

    method: str = DEFAULT_METHOD
    p_threshold: float = 0.9
    phase_rel_std_threshold: float = 0.1
    min_samples: int = 5
    limits: JointLimits | None = None
    max_joint_speed: float | None = None
    control_rate: float = 50.0
    reach_tol_deg: float = 2.0
    settle_time: float = 6.0
    n_alpha: int | None = None
    record_frames: int = 0
    frame_size: tuple[int, int] = (320, 240)

    def __post_init__(self) -> None:
        check_choice(self.method, "method", estimator_names())
        check_scalar(self.p_threshold, "p_threshold", 0.0, 1.0)
        check_scalar(self.phase_rel_std_threshold, "phase_rel_std_threshold", 0.0, strict_min=True)
        check_int(self.min_samples, "min_samples", minimum=1)
        check_scalar(self.control_rate, "control_rate", 0.0, strict_min=True)
        check_scalar(self.reach_tol_deg, "reach_tol_deg", 0.0, strict_min=True)
        check_scalar(self.settle_time, "settle_time", minimum=0.0)
        check_int(self.record_frames, "record_frames", minimum=0)
        if self.max_joint_speed is not None:
            check_scalar(self.max_joint_speed, "max_joint_speed", 0.0, strict_min=True)
        if self.limits is not None and not isinstance(self.limits, JointLimits):
            raise TypeError(f"Expected limits as a JointLimits, got {type(self.limits).__name__}")

    def arm_limits(self, sim: ArmSimulator) -> JointLimits:
        """The limits in force on ``sim``: ``limits`` or the simulator's, with the cap."""
        limits = self.limits or sim.limits
        if self.max_joint_speed is None:
            return limits
        capped = np.minimum(limits.velocity, self.max_joint_speed)
        return JointLimits(capped, limits.acceleration, f"{limits.source}; capped")


@dataclass(frozen=True, slots=True)
class LoopResult:
    """What happened in one closed-loop run (times in seconds since the onset).

    Attributes
    ----------
    policy : str
        ``"phase"`` (act on the online belief), ``"wait"`` (baseline, replaying the
        demonstrated motion) or ``"wait-direct"`` (baseline, fastest motion).
    true_task, task : str
        The trial's task and the recognised one (at the start of the motion).
    reaction_time : float
        When the arm started moving (NaN: never).
    reach_time : float
        When the arm reached its final predicted pose within ``reach_tol_deg`` (NaN: never).
    handover_time : float
        When the handover can happen: the arm has reached its pose and the person's hand
        has arrived (the later of ``reach_time`` and the end of the human movement).
    final_joint_error_deg : float
        RMS over the 7 joints between the arm's pose at handover (or at the end of the run)
        and the demonstrated final pose of this trial.
    handover_distance_cm : float
        End effector to the person's final hand position at that moment.
    human_duration : float
    t : array, shape (n_steps,)
    q : array, shape (n_steps, 7)
        Arm joint angles (rad).
    q_ref : array, shape (n_steps, 7)
        Commanded joints after the speed and acceleration limits (rad).
    ee : array, shape (n_steps, 3)
        End-effector positions (m).
    hand : array, shape (n_steps, 3)
        The person's true wrist (held at its final position after the movement).
    y : array, shape (n_steps, 3)
        What the motion capture saw (NaN: not seen, and after the movement).
    probabilities : array, shape (n_steps, n_tasks)
    phase : array, shape (n_steps,)
        Phase of the most probable task.
    names : tuple of str
    frames : list of (array uint8 (h, w, 3), array (n_path, 3))
        Rendered frames with the predicted end-effector path at that moment.
    limited_fraction : float
        Of the control steps after the arm started, the fraction in which the speed or
        acceleration limits changed the commanded motion (NaN: the arm never started).
    """

    policy: str
    true_task: str
    task: str
    reaction_time: float
    reach_time: float
    handover_time: float
    final_joint_error_deg: float
    handover_distance_cm: float
    human_duration: float
    t: FloatArray
    q: FloatArray
    q_ref: FloatArray
    ee: FloatArray
    hand: FloatArray
    y: FloatArray
    probabilities: FloatArray
    phase: FloatArray
    names: tuple[str, ...]
    frames: list = field(default_factory=list, repr=False)
    limited_fraction: float = np.nan


class _Recorder:
    """Per-step arrays of a run (internal)."""

    def __init__(self) -> None:
        self.rows: dict[str, list] = {
            k: [] for k in ("t", "q", "q_ref", "ee", "hand", "y", "p", "phase", "limited")
        }
        self.frames: list = []

    def add(self, **values: object) -> None:
        for key, value in values.items():
            self.rows[key].append(np.array(value, dtype=np.float64, copy=True))

    def arrays(self) -> dict[str, FloatArray]:
        return {k: np.array(v) for k, v in self.rows.items()}


def _rms_deg(a: FloatArray, b: FloatArray) -> float:
    return float(np.degrees(np.sqrt(np.mean((a - b) ** 2))))


def _advance(
    sim: ArmSimulator,
    rec: _Recorder,
    follower: JointFollower,
    q_target: FloatArray,
    tau: float,
    hand: FloatArray,
    y: FloatArray,
    probabilities: object,
    phase: float,
) -> tuple[FloatArray, FloatArray]:
    """One control step: limited command, physics, hand marker, record.

    Returns the new command and the arm's joint angles after the step.
    """
    q_cmd, limited = follower.step(q_target)
    sim.command(q_cmd)
    sim.step(max(int(round(follower.dt / sim.time_step)), 1))
    sim.set_hand(hand)
    q_now = sim.joints()
    rec.add(
        t=tau,
        q=q_now,
        q_ref=q_cmd,
        ee=sim.end_effector(),
        hand=hand,
        y=y,
        p=probabilities,
        phase=phase,
        limited=limited,
    )
    return q_cmd, q_now


def _finish(
    policy: str,
    sim: ArmSimulator,
    trial: Demonstration,
    true_task: str,
    task: str,
    names: tuple[str, ...],
    rec: _Recorder,
    t_start: float,
    t_reach: float,
    i_reach: int | None,
) -> LoopResult:
    a = rec.arrays()
    if i_reach is None:
        i, t_handover = len(a["t"]) - 1, np.nan
    else:
        i = min(max(i_reach, trial.n_steps - 1), len(a["t"]) - 1)
        t_handover = float(a["t"][i])
    return LoopResult(
        policy=policy,
        true_task=true_task,
        task=task,
        reaction_time=t_start,
        reach_time=t_reach,
        handover_time=t_handover,
        final_joint_error_deg=_rms_deg(a["q"][i], trial.robot[-1]),
        handover_distance_cm=float(100 * np.linalg.norm(a["ee"][i] - trial.human[-1])),
        human_duration=trial.duration,
        t=a["t"],
        q=a["q"],
        q_ref=a["q_ref"],
        ee=a["ee"],
        hand=a["hand"],
        y=a["y"],
        probabilities=a["p"],
        phase=a["phase"],
        names=names,
        frames=rec.frames,
        limited_fraction=(
            float(a["limited"][a["t"] >= t_start].mean()) if np.isfinite(t_start) else np.nan
        ),
    )


def run_phase_policy(
    sim: ArmSimulator,
    library: TaskLibrary,
    trial: Demonstration,
    true_task: str,
    rng: np.random.Generator,
    config: LoopConfig | None = None,
    mocap: MocapModel | None = None,
) -> LoopResult:
    """Play ``trial`` through the online filter and let the arm act early.

    Parameters
    ----------
    sim : ArmSimulator
        Reset to its home pose first.
    library : TaskLibrary
    trial : Demonstration
        An unseen trial at the control rate (human wrist and the demonstrated robot motion).
    true_task : str
    rng : numpy.random.Generator
        For the motion-capture noise and dropouts.
    config : LoopConfig, optional
    mocap : MocapModel, optional
        Default: 5 mm noise, 5 % dropouts, 0.3 occlusion bursts per second.

    Returns
    -------
    LoopResult
    """
    config = LoopConfig() if config is None else config
    mocap = MocapModel() if mocap is None else mocap
    sim.reset(sim.home)
    online = OnlineFilter(library, config.method, config.n_alpha)
    y_all = mocap.observe(trial.t, trial.human, rng)
    dt = 1.0 / config.control_rate
    n_steps = int(np.ceil((trial.duration + config.settle_time) / dt)) + 1
    rec = _Recorder()
    follower = JointFollower(sim.home, config.arm_limits(sim), dt)
    q_cmd = sim.home.copy()
    t_start = t_reach = np.nan
    i_reach = None
    task = None
    for i in range(n_steps):
        tau = i * dt
        moving = i < trial.n_steps
        y = y_all[i] if moving else np.full(trial.n_human, np.nan)
        belief = online.update(tau, y) if moving else online.belief
        best, phase = belief.task, belief.phase()
        if np.isnan(t_start) and (
            belief.probabilities[best] >= config.p_threshold
            and phase.std <= config.phase_rel_std_threshold * phase.value
            and belief.n_samples >= config.min_samples
        ):
            t_start, task = tau, best
        q_target = q_cmd
        if not np.isnan(t_start):
            q_target = online.predict_robot_mean(np.array([tau + dt]))[0]
            q_target = np.clip(q_target, sim.lower, sim.upper)
            q_final = online.final_pose().robot.mean[0]
        q_cmd, q_now = _advance(
            sim,
            rec,
            follower,
            q_target,
            tau,
            trial.human[min(i, trial.n_steps - 1)],
            y,
            list(belief.probabilities.values()),
            phase.value,
        )
        if config.record_frames and i % config.record_frames == 0:
            path = np.zeros((0, 3))
            if not np.isnan(t_start):
                future = np.linspace(tau, max(tau, 1.2 * trial.duration), 12)
                path = sim.forward_kinematics(
                    np.clip(online.predict_robot_mean(future), sim.lower, sim.upper)
                )
            rec.frames.append((sim.render(*config.frame_size), path))
        if (
            i_reach is None
            and not np.isnan(t_start)
            and _rms_deg(q_now, q_final) < config.reach_tol_deg
        ):
            t_reach, i_reach = tau, i
        if i_reach is not None and i >= max(i_reach, trial.n_steps) + int(0.3 / dt):
            break
    return _finish(
        "phase",
        sim,
        trial,
        true_task,
        task or belief.task,
        library.names,
        rec,
        t_start,
        t_reach,
        i_reach,
    )


def run_wait_policy(
    sim: ArmSimulator,
    library: TaskLibrary,
    aligned: Mapping[str, TimeAlignedProMP],
    trial: Demonstration,
    true_task: str,
    rng: np.random.Generator,
    config: LoopConfig | None = None,
    mocap: MocapModel | None = None,
    motion: str = "replay",
) -> LoopResult:
    """Baseline: wait for the end of the human movement, then act (time-aligned method).

    At the end the task is recognised on all samples and that task's
    :class:`TimeAlignedProMP` is conditioned on them (the last one at phase 1). Then

    - ``motion="replay"``: its robot trajectory is replayed from the start over the
      observed duration (the demonstrated pace);
    - ``motion="direct"``: the arm goes straight to the conditioned final pose as fast as
      the joint limits allow (each joint's time-optimal bang-bang motion): the fastest a
      robot that waits can be.

    Both within the same speed and acceleration limits as the phase policy.
    """
    motion = check_choice(motion, "motion", WAIT_MOTIONS)
    config = LoopConfig() if config is None else config
    mocap = MocapModel() if mocap is None else mocap
    sim.reset(sim.home)
    y_all = mocap.observe(trial.t, trial.human, rng)
    dt = 1.0 / config.control_rate
    n_steps = int(np.ceil((2 * trial.duration + config.settle_time) / dt)) + 1
    rec = _Recorder()
    follower = JointFollower(sim.home, config.arm_limits(sim), dt)
    q_cmd = sim.home.copy()
    t_start = t_reach = np.nan
    i_reach = None
    task, model, post, probs = None, None, None, np.full(len(library), 1.0 / len(library))
    q_final = sim.home
    for i in range(n_steps):
        tau = i * dt
        moving = i < trial.n_steps
        y = y_all[i] if moving else np.full(trial.n_human, np.nan)
        if not moving and task is None:
            seen = trial.t[: trial.n_steps]
            recognition = library.recognize(seen, y_all)
            task = recognition.task
            probs = np.array(list(recognition.probabilities.values()))
            model = aligned[task]
            post = model.condition(seen, y_all)
            t_start = tau
            duration_obs = model.promp.duration / post.alpha
            q_final = model.promp.final_pose(post).robot.mean[0]
        q_target = q_cmd
        if task is not None and motion == "direct":
            q_target = np.clip(q_final, sim.lower, sim.upper)
        elif task is not None:
            elapsed = min(tau - t_start + dt, duration_obs)
            q_target = np.clip(
                model.predict(np.array([elapsed]), post).robot.mean[0], sim.lower, sim.upper
            )
        q_cmd, q_now = _advance(
            sim,
            rec,
            follower,
            q_target,
            tau,
            trial.human[min(i, trial.n_steps - 1)],
            y,
            probs,
            np.nan,
        )
        if config.record_frames and i % config.record_frames == 0:
            rec.frames.append((sim.render(*config.frame_size), np.zeros((0, 3))))
        if i_reach is None and task is not None and _rms_deg(q_now, q_final) < config.reach_tol_deg:
            t_reach, i_reach = tau, i
            break
    return _finish(
        "wait" if motion == "replay" else "wait-direct",
        sim,
        trial,
        true_task,
        task or "",
        library.names,
        rec,
        t_start,
        t_reach,
        i_reach,
    )
