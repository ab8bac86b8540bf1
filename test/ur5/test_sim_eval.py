"""The pick-squeeze-place simulator and the Table-2 evaluation: physics sanity, the three controllers'
characteristic outcomes, and the `forceband sim-eval` command end to end (JSON + PNG on disk)."""
import json
import subprocess
import sys

import numpy as np
import pytest

from forceband_driver.objects import OBJECTS
from forceband_ur5.sim_eval import run_trial, squeeze_verdict
from forceband_ur5.world.gripper import STROKE_MM
from forceband_ur5.world.scene import NOMINAL_PLACEMENT, PickPlaceWorld, TrialConditions


def test_object_curves_match_table_2():
    for obj in OBJECTS.values():
        assert obj.force_at(obj.contact_width_mm) == 0.0
        assert obj.force_at(obj.width_at_20n_mm) == pytest.approx(20.0)
        assert obj.aperture_at(20.0) == pytest.approx(obj.width_at_20n_mm)
    assert OBJECTS["chips"].stiffness_at(10.0) < OBJECTS["bbq_small"].stiffness_at(10.0) / 20.0
    assert [o.weight_g for o in OBJECTS.values()] == [650, 280, 176, 290, 43, 580, 244, 210, 410]


def _lift(name, force_n, mu):
    """Close on the object to a fixed force, then lift 10 cm at the arm's acceleration limit."""
    obj = OBJECTS[name]
    world = PickPlaceWorld(obj, TrialConditions(mu=mu, stiffness_scale=1.0), np.random.default_rng(0),
                           start_position_m=(*NOMINAL_PLACEMENT.object_xy, 0.06), start_aperture_mm=STROKE_MM)
    from forceband_ur5.world.gripper import GripperCommand
    world.gripper.command(GripperCommand(obj.contact_width_mm + 10, 150, 235))
    for _ in range(200):
        world.step(0.005)
    world.gripper.command(GripperCommand(obj.aperture_at(force_n) - force_n / 4.0, 150, 235))
    for _ in range(200):
        world.step(0.005)
    world.tcp.target = world.tcp.position + [0.0, 0.0, 0.10]
    for _ in range(300):
        world.step(0.005)
    return world


def test_friction_decides_whether_the_grip_holds():
    mustard = OBJECTS["mustard"]
    held = _lift("mustard", 11.0, 0.6)
    assert held.object_z > 0.09 and not held.dropped
    weak = _lift("mustard", 3.0, 0.45)     # 2 * 0.45 * 3 N = 2.7 N < 0.65 kg * 9.81 m/s^2
    assert 2 * 0.45 * 3.0 < mustard.mass_kg * 9.81
    assert weak.object_z < 0.01


def test_squeeze_rule():
    mustard = OBJECTS["mustard"]
    assert squeeze_verdict(mustard, 11.0, 18.0, True, False)
    assert not squeeze_verdict(mustard, 11.0, 18.0, True, True), "crushed"
    assert not squeeze_verdict(mustard, 11.0, 18.0, False, False), "dropped"
    assert not squeeze_verdict(mustard, 11.0, 12.0, True, False), "outside the band"
    assert not squeeze_verdict(mustard, 16.5, 18.0, True, False), "not clearly above the hold force"
    assert squeeze_verdict(OBJECTS["chips"], 3.0, 3.0, True, False) is None


@pytest.mark.parametrize("name", ["mustard", "face_wash", "bbq_small"])
def test_force_plan_picks_squeezes_and_places(name):
    result = run_trial(name, "force", seed=0)
    assert result.pick_place_success and result.squeeze_success
    stage = np.asarray(result.trace["stage"])
    force = np.asarray(result.trace["force_n"])
    assert force[stage == 1].max() > force[stage == 0].max() + 3.0


def test_binary_gripper_cannot_squeeze():
    for seed in range(3):
        result = run_trial("face_wash", "binary", seed=seed)
        assert result.pick_place_success
        assert not result.squeeze_success
        assert result.squeeze_peak_n == pytest.approx(result.hold_force_n, abs=0.5), "one force throughout"


def test_continuous_gripper_is_unreliable_on_rigid_objects():
    rigid = [run_trial("bbq_small", "continuous", seed=s) for s in range(6)]
    soft = [run_trial("face_wash", "continuous", seed=s) for s in range(6)]
    assert sum(r.squeeze_success for r in rigid) < sum(r.squeeze_success for r in soft)
    assert sum(r.pick_place_success for r in rigid) < 6
    force_aware = [run_trial("bbq_small", "force", seed=s) for s in range(6)]
    assert sum(r.squeeze_success for r in force_aware) > sum(r.squeeze_success for r in rigid)


def test_a_hold_that_eases_during_the_carry_is_tallied_as_a_slip():
    """A force plan whose target falls to 1.5 N once the object is lifted (the learned policies' weak hold):
    held by the controller (above its release threshold) but too weak to carry mustard, so it slides out."""
    from forceband_ur5.controller import RELEASE_REQUEST_FORCE_N
    from forceband_ur5.plans import EndEffectorAction
    from forceband_ur5.sim_eval import FAILURE_COUNTS, PlanDriver, make_world, rollout, summarize
    from forceband_ur5.world.scene import SLIPPED

    class EasingDriver(PlanDriver):
        def action(self, tau, world):
            action = super().action(tau, world)
            if world.object_z > 0.03 and action.force_n > 0.0:
                return EndEffectorAction(action.position_m, action.rotation_6d, action.aperture, 1.5)
            return action

    assert 1.5 > RELEASE_REQUEST_FORCE_N
    world = make_world("mustard", 0)
    eased = rollout(world, EasingDriver("force", world), "force", "eased", 0, keep_trace=False)
    steady = run_trial("mustard", "force", 0, keep_trace=False)
    assert eased.dropped and eased.drop_cause == SLIPPED and not eased.pick_place_success
    assert not steady.dropped and steady.drop_cause == ""
    table = summarize([eased, steady], ["mustard"], ["eased", "force"])
    assert table["eased"]["total"]["dropped_slipped"] == 1 and table["force"]["total"]["dropped"] == 0
    assert set(FAILURE_COUNTS) <= set(table["eased"]["total"])


def test_sim_eval_command_writes_table_json_and_png(tmp_path):
    completed = subprocess.run(
        [sys.executable, "-m", "forceband_driver.forceband_cli", "sim-eval", "--controller", "force",
         "--objects", "mustard", "chips", "--trials", "2", "--out", str(tmp_path), "--quiet"],
        capture_output=True, text=True, timeout=120)
    assert completed.returncode == 0, completed.stderr
    assert "mustard" in completed.stdout and "N/A" in completed.stdout
    report = json.loads((tmp_path / "sim_eval.json").read_text())
    assert report["table"]["oracle force"]["mustard"]["trials"] == 2
    assert report["table"]["oracle force"]["chips"]["squeeze"] is None
    assert "missed / dropped (slipped)" in (tmp_path / "sim_eval.md").read_text()
    png = (tmp_path / "sim_eval_traces.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


def test_sim_eval_command_rejects_an_unknown_object(tmp_path):
    completed = subprocess.run(
        [sys.executable, "-m", "forceband_driver.forceband_cli", "sim-eval", "--objects", "banana",
         "--trials", "1", "--out", str(tmp_path), "--quiet"], capture_output=True, text=True, timeout=60)
    assert completed.returncode == 2
    assert "unknown objects ['banana']" in completed.stderr
    assert "Traceback" not in completed.stderr
