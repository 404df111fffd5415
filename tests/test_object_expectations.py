"""Expectations about objects: predicates over object boxes, on simulator ground truth and on exact boxes."""

from __future__ import annotations

import numpy as np
import pytest
from taskmon_plugins.expectations import ExpectationDetector
from taskmon_plugins.expectations.objects import box_gap, fraction_inside

from taskmon.detectors.frames import replay_trial
from taskmon.errors import TaskmonError
from taskmon.observation import observations_from_trial
from taskmon.robot.camera import intrinsics_matrix
from taskmon.robot.model import RobotModel
from taskmon.robot.projection import frame_box, hand_geometries
from taskmon.simulator.dataset import simulate_trial
from taskmon.task.loading import load_task
from taskmon.task.model import ObjectExpectation, TaskModel
from taskmon.trial.trial import GRIPPER, Stream, Trial

PICK = "armbench_pick_place"
OBJECT_NAMES = {"item_in_gripper", "item_held_waiting", "item_in_destination", "item_stays_in_destination"}


@pytest.fixture(scope="module")
def pick() -> TaskModel:
    return load_task(PICK)


def run(detector: ExpectationDetector, trial: Trial) -> list[dict]:
    """Every violation item, fed as the monitor does (frames, then action and trial ends)."""
    items: list[dict] = []
    previous = context = None
    for context in replay_trial(detector.task, trial, with_frames=trial.frames is not None,
                                on_start=detector.reset):
        score = detector.score(context)
        if previous is not None and previous.id != context.action.id:
            items += detector.action_ended(previous, context).details.items
        items += score.details.items
        previous = context.action
    items += detector.trial_ended(context).details.items
    return items


def names(items: list[dict]) -> set[str]:
    return {i["expectation"] for i in items}


def first(items: list[dict], name: str) -> dict:
    return min((i for i in items if i["expectation"] == name), key=lambda i: i["trial_time"])


# -- the simulator's failures -----------------------------------------------------------------------------
def test_nominal_pick_and_place_keeps_every_object_expectation(pick: TaskModel) -> None:
    detector = ExpectationDetector(pick)
    for seed in (0, 1, 2):
        assert names(run(detector, simulate_trial(pick, seed, None, video=False))) == set()


def test_item_beside_the_container_is_caught_only_by_the_inside_predicate(pick: TaskModel) -> None:
    detector = ExpectationDetector(pick)
    for seed in (0, 1):
        trial = simulate_trial(pick, seed, "placed_beside", video=False)
        found = run(detector, trial)
        assert names(found) == {"item_in_destination", "item_stays_in_destination"}  # every sensor reads nominal
        hit = first(found, "item_in_destination")
        assert hit["kind"] == "at_end" and hit["action"] == "place" and hit["value"] < 0.8
        assert hit["margin"] == pytest.approx(hit["value"] - 0.8)
        assert "object 'object' is" in hit["sentence"] and "inside 'destination_container'" in hit["sentence"]
        # the effect lasts: labelled from the put-down to the last frame
        (start, end), = trial.labels.anomalies
        assert end == trial.n_frames - 1
        assert trial.frame_times[start] == pytest.approx(trial.labels.extra["put_down_time"], abs=0.04)
        assert pick.failure_mode_by_name("placed_beside").signatures == ["item_in_destination",
                                                                         "item_stays_in_destination"]


def test_slip_breaks_near_end_effector_after_the_item_leaves_the_gripper(pick: TaskModel) -> None:
    trial = simulate_trial(pick, 0, "slip", video=False)
    found = run(ExpectationDetector(pick), trial)
    hit = first(found, "item_in_gripper")
    slip = trial.labels.extra["slip_time"]
    assert slip < hit["trial_time"] < slip + 0.5 and hit["action"] == "move_destination"
    assert hit["unit"] == "px" and hit["value"] > 10 and "from 'end_effector'" in hit["sentence"]
    assert "item_held_waiting" in names(found)


def test_book_falling_off_the_shelf_leaves_the_view() -> None:
    task = load_task("bookshelf_place")
    detector = ExpectationDetector(task)
    assert "book_in_view" not in names(run(detector, simulate_trial(task, 0, None, video=False)))
    trial = simulate_trial(task, 0, "book_falls", video=False)
    hit = first(run(detector, trial), "book_in_view")
    assert hit["action"] == "retract" and hit["value"] == 0.0 and "is not in view" in hit["sentence"]
    assert trial.labels.extra["fall_time"] < hit["trial_time"]


def test_missing_boxes_are_no_opinion(pick: TaskModel) -> None:
    """Occluded frames (no box) never violate: a slip whose item is hidden from the slip on goes unseen
    by the object checks, and a nominal trial with half its boxes missing stays quiet."""
    detector = ExpectationDetector(pick)
    trial = simulate_trial(pick, 0, "slip", video=False)
    hidden = trial.frame_times >= trial.labels.extra["slip_time"]
    trial.object_boxes["object"][hidden] = np.nan
    found = names(run(detector, trial))
    assert not found & OBJECT_NAMES and "carrying_force" in found  # the sensors still see it
    nominal = simulate_trial(pick, 1, None, video=False)
    rng = np.random.default_rng(0)
    for boxes in nominal.object_boxes.values():
        boxes[rng.random(len(boxes)) < 0.5] = np.nan
    assert names(run(detector, nominal)) == set()


def test_end_effector_box_from_the_urdf_when_the_trial_has_none(pick: TaskModel) -> None:
    trial = simulate_trial(pick, 2, "slip", video=False)
    robot = RobotModel.load("bundled:mobile_manipulator")
    hand = hand_geometries(robot, "end_effector")
    assert {robot.geometries[i].link for i in hand} == {"gripper_link", "gripper_left_finger_link",
                                                        "gripper_right_finger_link"}
    K = intrinsics_matrix(pick)
    errors = []
    for obs in observations_from_trial(trial, with_frames=False):
        recorded = obs.object_boxes["end_effector"]
        q = robot.configuration(obs.joint_positions, obs.joint_names)
        projected = frame_box(robot, q, obs.camera_pose, K, 320, 240, "end_effector", hand)
        if projected is not None and np.all(np.isfinite(recorded)):
            errors.append(np.abs(projected - recorded).max())
    assert len(errors) > 0.8 * trial.n_frames
    assert np.median(errors) < 1.5 and max(errors) < 8.0  # joint readings are sampled at 50 Hz, frames at 30
    # without the recorded box, near(item, end_effector) reads the projected one
    del trial.object_boxes["end_effector"]
    detector = ExpectationDetector(pick)
    assert {"item_in_gripper", "item_held_waiting"} <= names(run(detector, trial))
    trial.camera_poses = None  # and without a recorded camera pose: the camera frame by forward kinematics too
    assert {"item_in_gripper", "item_held_waiting"} <= names(run(detector, trial))
    nominal = simulate_trial(pick, 0, None, video=False)
    del nominal.object_boxes["end_effector"]
    assert names(run(detector, nominal)) == set()


def test_pixels_are_the_task_cameras_whatever_the_image_size(pick: TaskModel) -> None:
    """A trial rendered at half the camera's width: thresholds in camera pixels still hold and still catch."""
    detector = ExpectationDetector(pick)
    found = run(detector, simulate_trial(pick, 0, "slip", size=(160, 120)))
    full = run(detector, simulate_trial(pick, 0, "slip", video=False))
    assert names(found) == names(full)
    a, b = first(found, "item_held_waiting"), first(full, "item_held_waiting")
    assert a["value"] == pytest.approx(b["value"], abs=4.0)  # in 320-px pixels in both


# -- each predicate on exact boxes ---------------------------------------------------------------------------
def boxes_task(expectations: list[dict], rois: list[dict] | None = None) -> TaskModel:
    return TaskModel.model_validate({
        "schema_version": 1, "task": "boxes", "robot": {"name": "toy", "urdf": "bundled:mobile_manipulator",
                                                         "camera": {"frame": "head_camera_optical", "width": 100,
                                                                    "height": 100,
                                                                    "intrinsics": {"fx": 80, "fy": 80, "cx": 50,
                                                                                   "cy": 50}}},
        "modalities": ["video", "gripper"], "objects": ["cube", "tray"],
        "actions": [{"id": 1, "name": "wait"},
                    {"id": 2, "name": "push", "expectations": expectations, "rois": rois or []}]})


def boxes_trial(cube: np.ndarray, tray: np.ndarray | None = None) -> Trial:
    """10 Hz, action wait for 5 frames then push for the rest."""
    m = len(cube)
    times = np.arange(m) * 0.1
    boxes = {"cube": np.asarray(cube, float)}
    if tray is not None:
        boxes["tray"] = np.asarray(tray, float)
    return Trial(name="t", frame_times=times, actions=np.where(np.arange(m) < 5, 1, 2),
                 streams={GRIPPER: Stream(times, np.zeros(m))}, object_boxes=boxes)


def sliding(m: int = 15, speed: float = 4.0) -> np.ndarray:
    """A 10x10 cube that starts moving right at frame 8, ``speed`` px per frame."""
    x = 10 + speed * np.maximum(np.arange(m) - 8, 0)
    return np.c_[x, np.full(m, 40), x + 10, np.full(m, 50)]


def test_box_geometry() -> None:
    assert fraction_inside(np.array([0, 0, 10, 10.]), np.array([5, 0, 20, 20.])) == pytest.approx(0.5)
    assert fraction_inside(np.array([3, 3, 3, 3.]), np.array([0, 0, 5, 5.])) == 1.0
    assert box_gap(np.array([0, 0, 10, 10.]), np.array([13, 14, 20, 20.])) == pytest.approx(5.0)
    assert box_gap(np.array([0, 0, 10, 10.]), np.array([5, 5, 20, 20.])) == 0.0


def test_moved_and_still_since_the_action_start() -> None:
    task = boxes_task([{"name": "pushed", "object": "cube", "predicate": "moved", "by_px": 10, "when": "eventually",
                        "within_s": 0.6},
                       {"name": "untouched", "object": "cube", "predicate": "still", "within_px": 5}])
    found = run(ExpectationDetector(task), boxes_trial(sliding()))
    # push starts at frame 5 (0.5 s); the cube moves 4 px per frame from frame 9: 8 px at frame 10, 12 at frame 11
    assert names(found) == {"untouched"}
    hit = first(found, "untouched")
    assert hit["trial_time"] == pytest.approx(1.0) and hit["value"] == pytest.approx(8.0)
    assert hit["margin"] == pytest.approx(-3.0) and "moved 8.0 px since the start of the action" in hit["sentence"]
    slow = run(ExpectationDetector(task), boxes_trial(sliding(speed=1.0)))
    missed = first(slow, "pushed")
    assert missed["kind"] == "eventually" and missed["value"] == pytest.approx(3.0)
    assert "never moved within 0.60 s" in missed["sentence"]


def test_relative_to_cancels_a_common_motion() -> None:
    task = boxes_task([{"name": "on_tray", "object": "cube", "predicate": "still", "relative_to": "tray",
                        "within_px": 2}])
    cube = sliding()
    tray = cube + np.array([-5, -5, 5, 5])  # the tray moves with the cube (the camera pans)
    assert names(run(ExpectationDetector(task), boxes_trial(cube, tray))) == set()
    tray_still = np.tile([0, 30, 40, 60.], (15, 1))
    assert names(run(ExpectationDetector(task), boxes_trial(cube, tray_still))) == {"on_tray"}


def test_visible_reads_a_missing_box_as_out_of_view_only_when_the_trial_has_boxes() -> None:
    task = boxes_task([{"name": "cube_seen", "object": "cube", "predicate": "visible", "when": "at_end"}])
    cube = sliding()
    cube[-3:] = np.nan
    hit = first(run(ExpectationDetector(task), boxes_trial(cube)), "cube_seen")
    assert hit["kind"] == "at_end" and hit["value"] == 0.0
    trial = boxes_trial(sliding())
    trial.object_boxes = {}
    assert run(ExpectationDetector(task), trial) == []  # no boxes at all: no opinion


def test_inside_a_fixed_region_and_at_end() -> None:
    task = boxes_task([{"name": "in_zone", "object": "cube", "predicate": "inside", "of": "zone",
                        "when": "at_end"}], rois=[{"name": "zone", "box": [0, 0, 30, 100]}])
    found = run(ExpectationDetector(task), boxes_trial(sliding()))
    hit = first(found, "in_zone")  # the cube ends at x 38-48: outside the zone x < 30
    assert hit["value"] == 0.0 and hit["action"] == "push"
    assert names(run(ExpectationDetector(task), boxes_trial(sliding(speed=0.5)))) == set()


# -- the schema ------------------------------------------------------------------------------------------------
def test_yaml_syntax_and_defaults(pick: TaskModel) -> None:
    place = pick.action_by_name("place")
    e = next(x for x in place.expectations if x.name == "item_in_destination")
    assert isinstance(e, ObjectExpectation) and e.target == "destination_container" and e.threshold == 0.8
    assert [x.name for x in place.signal_expectations] == ["released"]
    near = ObjectExpectation(name="n", object="cup", predicate="near")
    assert near.target == "end_effector" and near.threshold == 10.0 and not near.at_least


@pytest.mark.parametrize("entry, message", [
    ("{name: x, object: object, predicate: nearby}", r"expectations\[0\]\.predicate: Input should be 'visible'"),
    ("{name: x, object: itme, predicate: visible}", r"expectations\[0\]\.object: unknown object 'itme'"),
    ("{name: x, object: object, predicate: inside, of: tote}", r"expectations\[0\]\.of: unknown object 'tote'"),
    ("{name: x, object: object, predicate: inside}", r"predicate 'inside' needs 'of'"),
    ("{name: x, object: object, predicate: near, by_px: 3}", r"'by_px' does not apply to predicate 'near'"),
    ("{name: x, object: object, predicate: still, when: eventually}", r"when: eventually needs 'within_s'"),
])
def test_bad_object_expectations_are_positioned_errors(tmp_path, entry: str, message: str) -> None:
    assert_positioned_error(tmp_path, entry, message, "gripper")


def assert_positioned_error(tmp_path, entry: str, message: str, modality: str) -> None:
    """A task whose one expectation is ``entry`` fails to load with ``message`` at that entry's line (10)."""
    text = (f"schema_version: 1\ntask: t\nrobot: {{name: r, urdf: bundled:mobile_manipulator}}\n"
            f"modalities: [{modality}]\nobjects: [object]\nactions:\n  - id: 0\n    name: a\n    expectations:\n"
            f"      - {entry}\n")
    path = tmp_path / "t.yaml"
    path.write_text(text)
    with pytest.raises(TaskmonError, match=message) as info:
        load_task(path)
    assert f"{path}:10:" in str(info.value)


def test_an_object_check_with_no_box_to_read_neither_held_nor_failed() -> None:
    """A person who came but did not take the object: 'hand_reaches_object' held, so the mode it defines
    (no_approach) is not named. With the hand out of view for the whole action the check had no opinion:
    it is reported unchecked, and the ranking does not count it against no_approach."""
    from taskmon.monitor.offline import monitor_trial

    task = load_task("handover_r2h")

    def monitored(hide_hand: bool):
        detector = ExpectationDetector(task)
        detector.fitted = True
        trial = simulate_trial(task, 3, "no_grasp", video=False)
        if hide_hand:
            trial.object_boxes["hand"][:] = np.nan
        report = monitor_trial(task, [detector], trial)
        interact = next(a for a in report.actions if a.name == "interact")
        return report.verdict, {c.name: c.reason for c in interact.candidates}

    verdict, reasons = monitored(False)
    assert verdict == "no_grasp" and "'hand_reaches_object' held" in reasons["no_approach"]
    verdict, reasons = monitored(True)
    assert "held" not in reasons["no_approach"]  # no opinion is not a check that held
    assert verdict == "no_approach"  # the shared evidence ties; the YAML lists no_approach first


def test_the_end_of_action_score_lists_the_object_checks_that_had_no_box(pick: TaskModel) -> None:
    detector = ExpectationDetector(pick)
    trial = simulate_trial(pick, 1, None, video=False)
    trial.object_boxes["destination_container"][:] = np.nan
    unchecked: set[str] = set()
    previous = None
    for context in replay_trial(pick, trial, with_frames=False, on_start=detector.reset):
        detector.score(context)
        if previous is not None and previous.id != context.action.id:
            unchecked |= set(detector.action_ended(previous, context).details.unchecked)
        previous = context.action
    unchecked |= set(detector.trial_ended(context).details.unchecked)
    assert {"item_in_destination", "item_stays_in_destination"} <= unchecked
    assert not unchecked & {"item_in_gripper", "item_held_waiting"}  # their boxes were there
