"""TSR/SSR arithmetic and table formatting against hand-computed examples."""

from __future__ import annotations

import pytest
from supermimic.bench.scoring import Trial, failure_causes, knocks, per_subtask_rate, ssr, tsr
from supermimic.bench.tables import NEEDS_VLM, Cell, markdown_table, table_json


def trial(*ok: bool, stage: str | None = None) -> Trial:
    return Trial(task="meal_prep", setting="video", ablation=None, seed=0, subtask_success=list(ok), failure_stage=stage)


def test_tsr_ssr_by_hand() -> None:
    # trial 1: 5/5, trial 2: 3/5, trial 3: 0/5, trial 4: 4/5
    trials = [trial(*[True] * 5), trial(True, True, True, False, False), trial(*[False] * 5, stage="plan"),
              trial(True, True, True, True, False, stage="execute")]
    assert tsr(trials) == pytest.approx(25.0)
    assert ssr(trials) == pytest.approx(100 * (1 + 0.6 + 0 + 0.8) / 4)  # 60.0
    assert per_subtask_rate(trials) == pytest.approx([75, 75, 75, 50, 25])
    causes = failure_causes(trials)
    assert causes["planning"] == 1 and causes["execution"] == 2 and "prediction" not in causes


def test_metrics_refuse_empty_input() -> None:
    with pytest.raises(ValueError):
        tsr([])
    with pytest.raises(ValueError):
        ssr([trial()])


def test_table_formats_cells_and_needs_vlm() -> None:
    rows = {
        "Super-Mimic (video)": {"meal_prep": Cell([trial(True, True), trial(True, False)]), "tidy_up": Cell([trial(False, False)])},
        "Super-Mimic (short_language)": {"meal_prep": Cell([], unavailable=NEEDS_VLM)},
    }
    md = markdown_table("Table I", "method", rows, ["meal_prep", "tidy_up"])
    assert "| method | Meal Prep | Tidy Up |" in md
    assert "| Super-Mimic (video) | 50 / 75 | 0 / 0 |" in md
    assert "| Super-Mimic (short_language) | needs VLM | not run |" in md
    js = table_json(rows, ["meal_prep", "tidy_up"])
    assert js["Super-Mimic (video)"]["meal_prep"] == {"available": True, "N": 2, "TSR": 50.0, "SSR": 75.0}
    assert js["Super-Mimic (short_language)"]["meal_prep"] == {"available": False, "reason": NEEDS_VLM}


def test_collateral_damage_is_listed_with_what_touched_each_displaced_object() -> None:
    """The scorer's motion records become one line per displaced object, and the honesty table lists them."""
    from supermimic.bench.__main__ import honesty_table

    motions = [
        {"command_id": "j:0:1", "moved": "can", "displaced": [], "displaced_by": {}},
        {"command_id": "j:3:2", "moved": "marker", "displaced": ["milk", "bottle"],
         "displaced_by": {"milk": ["approach: right_finger"], "bottle": []}},
        {"command_id": "j:4:1", "moved": None, "displaced": ["can"]},  # an older record: no contact field
    ]
    lines = knocks(motions)
    assert lines == ["3:2 (holding marker): milk by approach: right_finger",
                     "3:2 (holding marker): bottle by nothing but the table",
                     "4:1 (holding nothing): can by nothing but the table"]
    trial = Trial("tidy_up", "video", None, 1005, [True] * 5, displaced=["milk", "bottle", "can"], knocks=lines)
    table = honesty_table([trial, Trial("tidy_up", "video", None, 1006, [True] * 5)], ["tidy_up"])
    assert "| tidy_up | 2 |" in table and "| 1 | 0 |" in table  # one trial displaced something, none off the table
    assert "- tidy_up seed 1005: 3:2 (holding marker): milk by approach: right_finger" in table
