"""The simulated PR2 and the Hanoi scene in pybullet, shared by every process that keeps a
world of its own: the robot (ground truth), the motion planners and the TMP Interface (each
a mirror of the knowledge base). A physics client is always passed explicitly."""
