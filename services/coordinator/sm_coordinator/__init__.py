"""Super-Mimic coordinator service."""
