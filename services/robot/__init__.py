"""The robot service: one robot's driver, the stand-in for its controller. It has its
trajectories carried out and its camera rendered in the shared world (``services/world``)."""
