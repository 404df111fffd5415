"""Motion residuals (thesis chapter 4) and task-aware motion expectations.

Features (shared through the feature cache): dense optical flow, image
registration of consecutive frames, the camera motion expected from the
kinematics, and the robot body projected into the image. Detectors compare
what moved with what should have moved: the camera (e_c), the body (e_b),
the scene as predicted from its past motion (e_o), and the scene as the task
says it should move per action and region (motion expectation).

Sign convention used throughout: ``flow`` is the thesis' backward flow
``flow(I_t, I_{t-1})``: at each pixel x of frame t it holds the displacement
d such that I_{t-1}(x + d) ~ I_t(x). A scene point moving right between t-1
and t therefore has a negative x flow. Similarities (registration, expected
camera motion) are forward: they map frame t-1 coordinates to frame t
coordinates about the image centre.
"""
