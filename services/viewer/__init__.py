"""The viewer: robot, world model and ground truth, planned motions and the graph network,
as Foxglove's well-known messages (see ``node.py``)."""
