"""Super-Mimic planner service."""
