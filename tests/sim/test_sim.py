import numpy as np
import pytest

pytest.importorskip("pybullet")

import phasefilter as pf
from phasefilter.sim.arm import ArmSimulator, UnreachableTargetError
from phasefilter.sim.assembly import assembly_trial, make_assembly_dataset
from phasefilter.sim.observe import MocapModel
from phasefilter.sim.scenario import LoopConfig, run_phase_policy, run_wait_policy


@pytest.fixture(scope="module")
def sim():
    with ArmSimulator() as simulator:
        yield simulator


@pytest.fixture(scope="module")
def assembly(sim):
    return make_assembly_dataset(seed=0, sim=sim)


@pytest.fixture(scope="module")
def models(assembly):
    library = pf.TaskLibrary.fit(assembly, obs_noise=0.005)
    aligned = {n: pf.TimeAlignedProMP.fit(d, obs_noise=0.005) for n, d in assembly.items()}
    return library, aligned


def test_dataset_is_deterministic_and_seed_dependent(sim, assembly):
    again = make_assembly_dataset(seed=0, sim=sim)
    other = make_assembly_dataset(seed=1, sim=sim)
    assert {n: len(d) for n, d in assembly.items()} == {
        "plate_handover": 15,
        "screw_handover": 20,
        "hold_screwdriver": 13,
    }
    for name in assembly:
        for a, b in zip(assembly[name], again[name], strict=True):
            np.testing.assert_array_equal(a.t, b.t)
            np.testing.assert_array_equal(a.human, b.human)
            np.testing.assert_array_equal(a.robot, b.robot)
    assert not np.array_equal(assembly["plate_handover"][0].human, other["plate_handover"][0].human)


def test_durations_and_rates(assembly):
    durations = np.array([d.duration for demos in assembly.values() for d in demos])
    assert durations.min() >= 0.6 * 3.0 - 0.02 and durations.max() <= 1.6 * 3.0 + 0.02
    for demos in assembly.values():
        for d in demos:
            np.testing.assert_allclose(np.diff(d.t), 0.02, atol=1e-3)
            assert d.robot.shape == (d.n_steps, 7)


def test_robot_demos_reach_the_hand_and_respect_limits(sim, assembly):
    for demos in assembly.values():
        for d in demos:
            assert (d.robot >= sim.lower).all() and (d.robot <= sim.upper).all()
            miss = np.linalg.norm(sim.forward_kinematics(d.robot[-1]) - d.human[-1])
            if miss > 0.01:  # only where the hand ended beyond the arm's reach
                with pytest.raises(UnreachableTargetError):
                    sim.solve_ik(d.human[-1])
            assert miss < 0.03


def test_ik_reaches_reachable_targets_within_1cm(sim):
    rng = np.random.default_rng(0)
    errors = []
    for _ in range(25):
        q = sim.home + rng.uniform(-0.6, 0.6, 7)
        q = np.clip(q, sim.lower, sim.upper)
        target = sim.forward_kinematics(q)
        result = sim.solve_ik(target)
        errors.append(result.error)
        assert result.reached
        assert (result.q >= sim.lower).all() and (result.q <= sim.upper).all()
        np.testing.assert_allclose(sim.forward_kinematics(result.q), result.position)
    assert max(errors) < 0.01


def test_unreachable_target_is_an_error_or_a_flagged_nearest_pose(sim):
    with pytest.raises(UnreachableTargetError, match="out of reach"):
        sim.solve_ik([2.5, 0.0, 1.0])
    nearest = sim.solve_ik([2.5, 0.0, 1.0], on_unreachable="nearest")
    assert not nearest.reached and nearest.error > 1.0
    with pytest.raises(ValueError, match="target with shape"):
        sim.solve_ik([1.0, 0.0])
    with pytest.raises(ValueError, match="inside the joint limits"):
        sim.reset(np.full(7, 3.1))


def test_several_simulators_coexist():
    with ArmSimulator() as a, ArmSimulator() as b:
        a.reset(a.home + 0.2)
        b.reset(b.home)
        assert not np.allclose(a.joints(), b.joints())
        assert a.client != b.client


def test_render_is_a_real_image(sim):
    image = sim.render(160, 120)
    assert image.shape == (120, 160, 3) and image.dtype == np.uint8
    assert image.std() > 10  # not a blank frame
    px = sim.project(np.array([[0.5, 0.0, 0.95]]), 160, 120)
    np.testing.assert_allclose(px, [[80, 60]], atol=1)


def test_mocap_model_noise_and_gaps():
    rng = np.random.default_rng(3)
    t = np.arange(5000) * 0.02
    truth = np.zeros((5000, 3))
    y = MocapModel(noise_std=0.005, dropout=0.1, burst_rate=0.5).observe(t, truth, rng)
    missing = np.isnan(y)
    assert 0.1 < missing.any(axis=1).mean() < 0.4
    assert np.nanstd(y) == pytest.approx(0.005, rel=0.05)
    with pytest.raises(ValueError, match="dropout <= 1"):
        MocapModel(dropout=2.0)


@pytest.mark.parametrize("name", ["plate_handover", "screw_handover", "hold_screwdriver"])
def test_closed_loop_recognises_reaches_and_beats_waiting(sim, models, name):
    library, aligned = models
    rng = np.random.default_rng(
        {"plate_handover": 1, "screw_handover": 2, "hold_screwdriver": 3}[name]
    )
    trial = assembly_trial(sim, name, rng)
    phase = run_phase_policy(sim, library, trial, name, np.random.default_rng(10))
    wait = run_wait_policy(sim, library, aligned, trial, name, np.random.default_rng(10))
    fast = run_wait_policy(
        sim, library, aligned, trial, name, np.random.default_rng(10), motion="direct"
    )
    assert phase.task == name and wait.task == name and fast.task == name
    assert phase.reaction_time < wait.reaction_time
    assert phase.handover_time < fast.handover_time < wait.handover_time
    # the fastest waiting robot: no sooner than the limits allow after the person stops
    assert fast.handover_time >= trial.duration + sim.limits.min_time(sim.home, fast.q[-1]) - 0.1
    assert fast.final_joint_error_deg < 5.0 and fast.policy == "wait-direct"
    for run in (phase, wait, fast):  # every command within the speed limits
        speed = np.abs(np.diff(run.q_ref, axis=0)) * 50.0
        assert (speed <= sim.limits.velocity * (1 + 1e-9)).all()
    assert phase.handover_distance_cm < 5.0
    assert phase.final_joint_error_deg < 5.0
    assert (phase.q >= sim.lower - 1e-6).all() and (phase.q <= sim.upper + 1e-6).all()


def test_loop_config_validation():
    with pytest.raises(ValueError, match="method to be one of"):
        LoopConfig(method="magic")
    with pytest.raises(ValueError, match="max_joint_speed > 0"):
        LoopConfig(max_joint_speed=0.0)
