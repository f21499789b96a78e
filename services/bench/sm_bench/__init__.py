"""Benches that drive several services' code in one process, so they depend on every service (its pyproject says
so). No service imports another; these benches may, and nothing imports them.

- ``python -m sm_bench.planner``: keyframes, sequence recovery, endpoint latency and VLM request sizes, on demos
  rendered by the robot's demo renderer and scenes segmented by perception's tabletop segmentation;
- ``python -m sm_bench.perception``: frames per second and memory per perception endpoint, on rendered demos and
  simulator scenes.
"""
