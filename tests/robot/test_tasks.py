from __future__ import annotations

import pytest
import yaml
from sm_robot.sim.world import sample_layout
from sm_robot.tasks import load_task, task_names
from sm_robot.tasks.spec import footprint_radius


def test_bundled_tasks_have_the_papers_subtask_counts():
    assert task_names() == ["irregular_traversal", "meal_prep", "tidy_up"]
    counts = {n: len(load_task(n).sequence) for n in task_names()}
    assert counts == {"meal_prep": 5, "tidy_up": 5, "irregular_traversal": 8}


def test_objects_and_receptacles_look_distinct():
    for name in task_names():
        task = load_task(name)
        looks = [o.look for o in task.objects] + [r.look for r in task.receptacles]
        assert len(set(looks)) == len(looks), name
        assert task.robot_scene.table_rgba != task.demo_scene.table_rgba or name == ""


def test_task_loads_from_any_file_and_rejects_bad_references(tmp_path):
    data = load_task("meal_prep").model_dump()
    data["name"] = "my_task"
    path = tmp_path / "my_task.yaml"
    path.write_text(yaml.safe_dump(data))
    assert load_task(path).name == "my_task"
    data["sequence"][0]["destination"] = "nowhere"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ValueError, match="nowhere"):
        load_task(path)
    with pytest.raises(ValueError, match="unknown task"):
        load_task("no_such_task")


@pytest.mark.parametrize("name", ["meal_prep", "tidy_up", "irregular_traversal"])
def test_layouts_are_seeded_separated_and_reachable(name):
    task = load_task(name)
    for seed in range(10):
        a, b = sample_layout(task, seed), sample_layout(task, seed)
        assert a == b
        objs = task.objects
        for i, o in enumerate(objs):
            x, y, _ = a[o.name]
            assert (x * x + y * y) ** 0.5 <= task.layout.reach
            for p in objs[i + 1:]:
                d = ((x - a[p.name][0]) ** 2 + (y - a[p.name][1]) ** 2) ** 0.5
                assert d >= footprint_radius(o) + footprint_radius(p) + task.layout.min_gap - 1e-9
    assert sample_layout(task, 0) != sample_layout(task, task.layout.demo_seed_offset)


@pytest.mark.parametrize("name", ["meal_prep", "tidy_up", "irregular_traversal"])
def test_every_seed_of_both_scenes_gets_a_layout(name):
    task = load_task(name)
    for seed in [*range(0, 60), *range(1000, 1060), *range(5000, 5030)]:
        for scene in ("robot", "demo"):
            lay = sample_layout(task, task.scene_seed(seed, scene))
            assert set(lay) == {o.name for o in task.objects} | {r.name for r in task.receptacles}


def test_crowded_task_relaxes_deterministically_instead_of_failing():
    data = load_task("tidy_up").model_dump()
    data["layout"]["min_gap"] = 0.30  # no seed can keep 30 cm between five objects in this region
    task = load_task_from_dict(data)
    a, b = sample_layout(task, 7), sample_layout(task, 7)
    assert a == b
    for o in task.objects:
        x, y, _ = a[o.name]
        assert task.layout.region_x[0] - 1e-9 <= x <= task.layout.region_x[1] + 1e-9
    data["objects"] = [dict(o, name=f"{o['name']}_{i}") for i in range(6) for o in data["objects"]]
    data["sequence"] = [{"object": data["objects"][0]["name"], "destination": "basket"}]
    huge = load_task_from_dict(data)  # 30 objects: only the grid fallback can place them
    lay = sample_layout(huge, 3)
    assert len(lay) == 30 + len(huge.receptacles) and lay == sample_layout(huge, 3)


def load_task_from_dict(data):
    from sm_robot.tasks.spec import TaskSpec

    return TaskSpec.model_validate(data)
