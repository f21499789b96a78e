"""Error codes are part of the contract: every code a service, the geometry or the coordinator raises is a member of
one of the enums in ``supermimic.contracts.errors``, never a bare string, and each has a declared meaning."""

from __future__ import annotations

import ast
from pathlib import Path

from supermimic.contracts import errors

ROOT = Path(__file__).resolve().parents[2]
# call -> position of its code argument (or None: keyword ``code`` only)
RAISERS = {"ServiceError": 1, "PlanningError": 0, "TrajectoryError": 0, "JobError": None, "error_response": 1,
           "WaypointOutOfLimits": None, "BackendMissing": None}


def _code_args(tree: ast.AST):
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        f = node.func
        name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else None
        if name == "__init__" and len(node.args) >= 2 and isinstance(node.args[0], ast.Constant) \
                and isinstance(node.args[0].value, int):
            yield node, node.args[1]  # super().__init__(status, code, ...) of a ServiceError subclass
            continue
        if name not in RAISERS:
            continue
        pos = RAISERS[name]
        if pos is not None and len(node.args) > pos:
            yield node, node.args[pos]
        for kw in node.keywords:
            if kw.arg == "code":
                yield node, kw.value


def _sources() -> list[Path]:
    files = [p for d in ("services", "shared") for p in (ROOT / d).rglob("*.py")]
    return [p for p in files if p.name != "errors.py" or "contracts" not in p.parts]


def test_every_raised_code_is_a_declared_enum_member():
    enums = {e.__name__: e for e in errors.ENUMS}
    bad, seen = [], set()
    for path in _sources():
        for node, arg in _code_args(ast.parse(path.read_text(), str(path))):
            where = f"{path.relative_to(ROOT)}:{node.lineno}"
            if isinstance(arg, ast.Constant):
                bad.append(f"{where}: bare string code {arg.value!r}")
            elif isinstance(arg, ast.Attribute) and isinstance(arg.value, ast.Name) and arg.value.id in enums:
                if arg.attr not in enums[arg.value.id].__members__:
                    bad.append(f"{where}: {arg.value.id}.{arg.attr} is not declared")
                seen.add(f"{arg.value.id}.{arg.attr}")
            elif isinstance(arg, ast.JoinedStr):
                bad.append(f"{where}: a code built from a format string")
    assert not bad, "\n".join(bad)
    assert len(seen) > 60  # the walk found the services' raise sites


def test_codes_are_unique_and_each_has_a_meaning():
    values = [c.value for e in errors.ENUMS for c in e]
    assert len(values) == len(set(values))
    for v in values:
        assert v in errors.MEANING
    # what the coordinator's loop reads
    assert errors.meaning("waypoint_out_of_limits").category is errors.Category.ATTEMPT
    assert errors.meaning("track_lost") == errors.Meaning(errors.Category.ATTEMPT, "prediction")
    assert errors.meaning("unmatched_objects").category is errors.Category.STEP
    assert errors.meaning("bad_input").category is errors.Category.INTERNAL  # a caller bug fails the job
    assert errors.meaning("something_a_foreign_server_said").category is errors.Category.INTERNAL


def test_a_trajectory_error_carries_a_declared_code():
    import pytest
    from supermimic.geometry import TrajectoryError

    assert TrajectoryError("track_lost", "x").code is errors.TrajectoryCode.TRACK_LOST
    with pytest.raises(ValueError):
        TrajectoryError("made_up", "x")
