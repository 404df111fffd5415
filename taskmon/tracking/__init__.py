"""Where the robot is in its task: recorded timelines, behaviour trees, predictors."""
