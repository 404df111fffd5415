"""The robot: kinematics from a URDF (pinocchio), camera intrinsics and the body projected into the image."""

from taskmon.robot.camera import intrinsics_matrix, project_points, scale_intrinsics
from taskmon.robot.model import LinkGeometry, RobotModel
from taskmon.robot.projection import BodyProjection, body_mask, expected_body_flow, project_body

__all__ = ["BodyProjection", "LinkGeometry", "RobotModel", "body_mask", "expected_body_flow", "intrinsics_matrix",
           "project_body", "project_points", "scale_intrinsics"]
