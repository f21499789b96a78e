"""The paper's Table I (settings) and Table II (ablations) as Markdown and JSON."""

from __future__ import annotations

from dataclasses import dataclass

from supermimic.bench.scoring import Trial, ssr, tsr

TASK_TITLES = {"meal_prep": "Meal Prep", "tidy_up": "Tidy Up", "irregular_traversal": "Irregular Traversal"}
NEEDS_VLM = "needs VLM"


@dataclass
class Cell:
    """One table cell: either measured trials, or a reason it could not be run (e.g. 'needs VLM')."""

    trials: list[Trial]
    unavailable: str | None = None

    def text(self) -> str:
        if self.unavailable:
            return self.unavailable
        if not self.trials:
            return "not run"
        return f"{tsr(self.trials):.0f} / {ssr(self.trials):.0f}"

    def as_json(self) -> dict:
        if self.unavailable or not self.trials:
            return {"available": False, "reason": self.unavailable or "not run"}
        return {"available": True, "N": len(self.trials), "TSR": round(tsr(self.trials), 2), "SSR": round(ssr(self.trials), 2)}


def markdown_table(title: str, row_label: str, rows: dict[str, dict[str, Cell]], tasks: list[str]) -> str:
    """Rows keyed by label, columns by task; cells read 'TSR / SSR' in percent, as in the paper."""
    head = [row_label] + [TASK_TITLES.get(t, t) for t in tasks]
    lines = [f"**{title}** (TSR / SSR %)", "", "| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for label, cells in rows.items():
        lines.append("| " + " | ".join([label] + [cells.get(t, Cell([])).text() for t in tasks]) + " |")
    return "\n".join(lines)


def table_json(rows: dict[str, dict[str, Cell]], tasks: list[str]) -> dict:
    return {label: {t: cells.get(t, Cell([])).as_json() for t in tasks} for label, cells in rows.items()}
