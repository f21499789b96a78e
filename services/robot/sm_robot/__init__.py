"""Super-Mimic robot service."""
