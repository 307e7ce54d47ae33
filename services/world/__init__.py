"""The simulated world every robot of a scene lives in (``node.py``) and its physics."""
