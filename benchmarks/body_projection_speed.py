"""Cost of the robot body's mask and expected flow per frame (taskmon.robot.projection), 320x240.

Usage: python benchmarks/body_projection_speed.py [--repeats 3]

Runs over the frames of one simulated bookshelf trial (the arm and the camera move) and reports the
median over repeats of the mean milliseconds per frame for ``project_body`` (mask, link ids,
polygons), ``body_mask`` (mask only) and ``expected_body_flow``; the baseline is one forward
kinematics pass per frame (``RobotModel.link_poses``), which every one of them includes.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np


def main(argv: list[str] | None = None) -> int:
    from taskmon.robot import RobotModel, body_mask, expected_body_flow, project_body
    from taskmon.simulator import simulate_trial
    from taskmon.trial.trial import JOINT_POSITIONS

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args(argv)
    robot = RobotModel.load("bundled:mobile_manipulator")
    trial = simulate_trial("bookshelf_place", 1, None, video=False)
    K = np.array(trial.camera_info["K"])
    w, h = trial.camera_info["width"], trial.camera_info["height"]
    q = robot.configurations(trial.per_frame(JOINT_POSITIONS), trial.joint_names)
    cams = trial.camera_poses
    cases = {
        "forward kinematics (baseline)": lambda i: robot.link_poses(q[i]),
        "project_body": lambda i: project_body(robot, q[i], cams[i], K, w, h),
        "body_mask": lambda i: body_mask(robot, q[i], cams[i], K, w, h),
        "expected_body_flow": lambda i: expected_body_flow(robot, q[i - 1], q[i], cams[i - 1], cams[i], K, (w, h)),
    }
    results = {}
    for name, fn in cases.items():
        runs = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            for i in range(1, trial.n_frames):
                fn(i)
            runs.append((time.perf_counter() - start) / (trial.n_frames - 1) * 1000)
        results[name] = statistics.median(runs)
    base = results["forward kinematics (baseline)"]
    print(f"{trial.n_frames - 1} frames at {w}x{h}, median of {args.repeats} runs")
    for name, ms in results.items():
        print(f"  {name:32s} {ms:6.2f} ms/frame  {ms / base:6.1f} x baseline")
    return 0


if __name__ == "__main__":
    sys.exit(main())
