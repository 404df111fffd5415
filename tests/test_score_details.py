"""Typed score details: the fields the core reads, the old dict's reading and writing, signature names."""

from __future__ import annotations

from taskmon.detectors import Score, ScoreDetails
from taskmon.monitor.fusion import expectation_names
from taskmon.task import load_task


def test_a_plain_dict_becomes_typed_fields_and_extras() -> None:
    score = Score(1.0, details={"violations": ["holding"], "items": [{"expectation": "holding", "sentence": "s"}],
                                "expectation": "unexpected_motion:book", "loglik": -3.5})
    details = score.details
    assert isinstance(details, ScoreDetails)
    assert details.violations == ["holding"] and details.check == "unexpected_motion:book"
    assert details.items[0]["sentence"] == "s"
    assert details.extras == {"loglik": -3.5}
    assert details.names() == ("holding", "unexpected_motion:book")
    assert expectation_names(details) == ("holding", "unexpected_motion:book")


def test_the_old_dict_reads_and_writes_still_work() -> None:
    details = ScoreDetails(violations=["a"], extras={"progress": 0.5})
    assert details["violations"] == ["a"] and details["progress"] == 0.5
    assert details.get("missing", 7) == 7 and details.get("expectation") is None
    assert "violations" in details and "items" not in details and "progress" in details
    details["action"] = "grasp"
    details["expectation"] = "missing_motion:hand"
    details["violations"] = [{"expectation": "b"}, "c"]  # items or names, as plugins wrote them
    assert details.extras["action"] == "grasp" and details.check == "missing_motion:hand"
    assert details.violations == ["b", "c"]
    details["expectations"] = ["d"]  # the old "expectations" key adds names
    assert details.violations == ["b", "c", "d"]
    assert details.to_json()["extras"] == {"progress": 0.5, "action": "grasp"}


def test_a_malformed_known_key_lands_in_extras_not_in_a_field() -> None:
    details = ScoreDetails.from_mapping({"artifacts": "not a list", "expectation": 3})
    assert details.artifacts == [] and details.check is None
    assert details.extras == {"artifacts": "not a list", "expectation": 3}


def test_detectors_list_the_names_a_signature_may_use() -> None:
    from taskmon_plugins.expectations.detector import ExpectationDetector
    from taskmon_plugins.motion.motion_expectation import MotionExpectationDetector

    task = load_task("bookshelf_place")
    names = ExpectationDetector(task).signature_names()
    assert {"holding_book_force", "gripper_opens"} <= names  # two of the YAML's expectation names
    assert {"expectations", "duration_too_long", "duration_too_short", "action_order"} <= names
    motion = MotionExpectationDetector(task).signature_names()
    assert {"unexpected_motion:neighbours", "unexpected_motion:image", "motion_expectation"} <= motion
    # every signature the bundled task writes for the motion expectation is one it can report
    used = {s for mode in task.failure_modes for s in mode.signatures if ":" in s}
    assert used and used <= motion
