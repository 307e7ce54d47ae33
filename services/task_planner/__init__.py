"""The Task Planner: owns the graph network and the loop of Algorithm 1; never geometry."""
