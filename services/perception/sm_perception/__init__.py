"""Super-Mimic perception service."""
