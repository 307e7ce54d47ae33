"""The motion planner service: one process per agent, OMPL planners over a pybullet world of
its own that mirrors the knowledge base (``service.MotionPlanner`` is its domain core)."""
