"""The Knowledge Base: the robot's versioned model of the world."""
