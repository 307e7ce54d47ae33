"""Scene Perception: detections with measured uncertainty from the robot's head-camera RGB-D."""
