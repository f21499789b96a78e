"""Super-Mimic videogen service."""
