"""Hardware doubles for the robot service tests (never shipped with the service)."""
