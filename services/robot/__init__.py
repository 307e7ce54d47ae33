"""The Robot service: the stand-in for the real PR2. It owns the ground-truth pybullet world,
executes each trajectory at most once, holds grasped objects and serves head-camera frames."""
