"""Perception algorithms as plain functions on numpy arrays: no HTTP, no Redis, no model weights."""
