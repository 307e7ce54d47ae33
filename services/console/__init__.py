"""The operator console: a web page on loopback, served by a stack service, that shows the
live graph network and the mission's budgets, and sends an operator's verdicts on the
decisions the Task Planner waits for (operator mode)."""
