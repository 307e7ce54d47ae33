"""Lab equipment as agents: each device of a graph (``steriliser``, ``heater``) is a process
that knows what is inside it (from the knowledge base), runs timed cycles and enters what
a cycle makes true into the knowledge base."""
