"""Synthetic human demonstrations: a MediaPipe-detectable hand moving the task's objects in the demo scene."""
