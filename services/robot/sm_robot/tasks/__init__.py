"""The paper's three tasks as data files (YAML), loaded and validated by `sm_robot.tasks.spec`."""

from sm_robot.tasks.spec import (
    TASKS_DIR,
    Layout,
    ObjectSpec,
    ReceptacleSpec,
    SequenceStep,
    SuccessSpec,
    TaskSpec,
    load_task,
    task_names,
)

__all__ = [
    "TASKS_DIR", "Layout", "ObjectSpec", "ReceptacleSpec", "SequenceStep", "SuccessSpec", "TaskSpec", "load_task",
    "task_names",
]
