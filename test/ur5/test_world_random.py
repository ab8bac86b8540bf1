"""The randomised pick-squeeze-place world: layouts from the demonstrator's distribution, the yaw-aligned grasp,
tracker-noisy object poses, and a plan that ignores the layout failing where the one that reads it succeeds."""
import numpy as np
import pytest

from forceband_driver import task
from forceband_driver.objects import OBJECTS
from forceband_ur5.sim_eval import PlanDriver, make_world, rollout, run_trial
from forceband_ur5.plans import ScriptedPlan
from forceband_ur5.world.gripper import GripperCommand
from forceband_ur5.world.scene import (HOME_POSITION_M, LET_GO, NOMINAL_PLACEMENT, SLIPPED, TRACKER_BIAS_SIGMA_M,
                                       YAW_TOLERANCE_RAD, PickPlaceWorld, TrialConditions)


def test_layouts_come_from_the_task_distribution_and_the_seed():
    worlds = [make_world("ketchup", seed) for seed in range(40)]
    xy = np.array([w.object_xy for w in worlds])
    yaw = np.array([w.object_yaw for w in worlds])
    assert task.OBJECT_X_RANGE_M[0] <= xy[:, 0].min() and xy[:, 0].max() <= task.OBJECT_X_RANGE_M[1]
    assert task.OBJECT_Y_RANGE_M[0] <= xy[:, 1].min() and xy[:, 1].max() <= task.OBJECT_Y_RANGE_M[1]
    assert np.ptp(xy[:, 0]) > 0.1 and np.ptp(xy[:, 1]) > 0.15 and np.ptp(yaw) > 1.2, "spread over the ranges"
    targets = np.array([w.target_xy for w in worlds])
    distance = np.linalg.norm(targets - xy, axis=1)
    assert (distance >= task.TARGET_DISTANCE_RANGE_M[0] - 1e-9).all() and (distance <= task.TARGET_DISTANCE_RANGE_M[1] + 1e-9).all()
    again = make_world("ketchup", 7)
    assert again.placement == worlds[7].placement and again.conditions == worlds[7].conditions
    assert make_world("ketchup", 7).placement != task.draw_placement(np.random.default_rng(7)), \
        "evaluation layouts come from a stream of their own"
    assert all(np.allclose(w.tcp.position, HOME_POSITION_M) for w in worlds), "the start does not reveal the layout"


def test_tracker_reports_the_pose_with_a_per_trial_bias_and_jitter():
    world = make_world("mustard", 3)
    reports = np.array([world.reported_object_pose() for _ in range(400)])
    bias = reports[:, :2, 3].mean(axis=0) - world.object_xy
    np.testing.assert_allclose(bias, world.conditions.tracker_bias_m, atol=3e-4)
    jitter = reports[:, :2, 3].std(axis=0)
    assert (jitter > 5e-4).all() and (jitter < 2e-3).all()
    biases = np.array([make_world("mustard", s).conditions.tracker_bias_m for s in range(200)])
    assert biases.std() == pytest.approx(TRACKER_BIAS_SIGMA_M, rel=0.2)


def _descend(yaw_offset: float, lateral_m: float, aperture_mm: float = None):
    """Open jaws brought straight down onto the nominal object, turned and shifted along the jaw axis."""
    obj = OBJECTS["ketchup"]
    world = PickPlaceWorld(obj, TrialConditions(mu=0.6, stiffness_scale=1.0), np.random.default_rng(0),
                           NOMINAL_PLACEMENT, start_position_m=(0.45 + lateral_m, 0.0, 0.25))
    c, s = np.cos(yaw_offset), np.sin(yaw_offset)
    world.tcp.rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ world.tcp.rotation
    world.tcp.target_rotation = world.tcp.rotation.copy()
    world.gripper.command(GripperCommand(aperture_mm or obj.contact_width_mm + 15.0, 150.0, 20.0))
    world.tcp.target = np.array([0.45 + lateral_m, 0.0, task.GRASP_HEIGHT_M])
    for _ in range(400):
        world.step(0.005)
    return world


def test_the_jaws_must_line_up_with_the_object_and_straddle_it():
    assert _descend(0.0, 0.0).engaged
    assert _descend(np.pi, 0.0).engaged, "a box is symmetric under a half turn"
    turned = _descend(YAW_TOLERANCE_RAD + np.radians(5), 0.0)
    assert turned.missed and not turned.engaged and "jaws turned" in turned.miss_reason
    assert _descend(YAW_TOLERANCE_RAD - np.radians(5), 0.0).engaged
    shifted = _descend(0.0, 0.009)     # 7.5 mm of clearance per side with a 15 mm pre-shape
    assert shifted.missed and "fingertip on the object" in shifted.miss_reason
    assert _descend(0.0, 0.006).engaged


def test_jaws_that_leave_an_object_standing_can_grasp_it_again_but_not_once_it_was_lifted():
    world = _descend(0.0, 0.0)
    assert world.engaged

    def go(x_offset_m, z_m, gripper=None, steps=400):
        if gripper is not None:
            world.gripper.command(gripper)
        world.tcp.target = np.array([0.45 + x_offset_m, 0.0, z_m])
        for _ in range(steps):
            world.step(0.005)

    go(0.0, task.GRASP_HEIGHT_M + 0.05)
    assert not world.engaged and not world.released and not world.missed, "lifted off it without closing"
    assert world.object_z == 0.0 and np.allclose(world.object_xy, NOMINAL_PLACEMENT.object_xy)
    go(0.0, task.GRASP_HEIGHT_M)
    assert world.engaged, "the second approach straddles it again"
    go(0.0, task.GRASP_HEIGHT_M, GripperCommand(0.0, 150.0, 20.0))
    go(0.0, 0.15)
    assert world.object_z > 0.05, "gripped and lifted"
    go(0.0, 0.15, GripperCommand(85.0, 150.0, 20.0))
    assert world.dropped and world.released and world.release_cause == LET_GO
    go(0.0, 0.25)
    go(0.0, task.GRASP_HEIGHT_M)
    assert not world.engaged, "a dropped object is not picked up again"


def test_a_grip_that_eases_in_the_air_lets_the_object_slip_out():
    world = _descend(0.0, 0.0)
    obj = world.obj
    world.gripper.command(GripperCommand(obj.aperture_at(10.0) - 2.0, 150.0, 20.0))
    for _ in range(200):
        world.step(0.005)
    world.tcp.target = np.array([0.45, 0.0, 0.15])
    for _ in range(300):
        world.step(0.005)
    assert world.object_z > 0.05 and world.engaged, "held at 10 N"
    capacity_n = 2 * world.conditions.mu * 1.0
    assert capacity_n < obj.mass_kg * 9.81, "1 N cannot carry it"
    world.gripper.command(GripperCommand(obj.aperture_at(1.0), 150.0, 20.0))
    for _ in range(400):
        world.step(0.005)
    assert world.dropped and world.release_cause == SLIPPED
    assert world.gripper.aperture_mm < obj.contact_width_mm, "the jaws never opened: it slid off the pads"


def test_a_plan_that_ignores_the_layout_fails_where_the_one_that_reads_it_succeeds():
    read, blind = [], []
    for seed in range(6):
        read.append(run_trial("face_wash", "force", seed, keep_trace=False).pick_place_success)
        world = make_world("face_wash", seed)
        driver = PlanDriver("force", world)
        driver.plan = ScriptedPlan("force", world.obj, world.rng, NOMINAL_PLACEMENT.object_xy, 0.0,
                                   NOMINAL_PLACEMENT.target_xy)
        blind.append(rollout(world, driver, "force", "blind", seed, keep_trace=False).pick_place_success)
    assert sum(read) >= 5
    assert sum(blind) == 0


def test_a_held_object_turns_and_travels_with_the_gripper():
    result = run_trial("mustard", "force", 2, keep_trace=False)
    assert result.pick_place_success
    world = make_world("mustard", 2)
    rollout(world, PlanDriver("force", world), "force", "force", 2, keep_trace=False)
    assert np.linalg.norm(world.object_xy - world.target_xy) <= 0.03
    assert abs(world.object_yaw - world.placement.object_yaw) < np.radians(5), "carried without turning"


def test_the_robot_starts_where_and_as_the_demonstrations_start():
    """A policy's first observation must look like a demonstration's first frame: the TCP inside the spread of
    the demonstrations' starting pinch points and the jaws at their starting opening (not fully open)."""
    from forceband_driver.subject import UserProfile
    from forceband_driver.subject.demonstration import simulate_demonstration

    user = UserProfile.from_seed(3)
    cases = (("ketchup", 0), ("face_wash", 1), ("mustard", 2), ("chips", 3))
    starts = [simulate_demonstration(user, name, seed=seed) for name, seed in cases]
    positions = np.array([d.pinch_pose_scene[0][:3, 3] for d in starts])
    openings_mm = np.array([1000 * d.aperture_m[0] for d in starts])
    world = make_world("ketchup", 0)
    assert np.abs(positions[:, :2] - world.tcp.position[:2]).max() <= task.START_OFFSET_M + 1e-9
    assert positions[:, 2].min() - 0.03 <= world.tcp.position[2] <= positions[:, 2].max() + 0.03
    np.testing.assert_allclose(world.gripper.aperture_mm, openings_mm, atol=1.0)
