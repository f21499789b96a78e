"""Versioned prompt files of the VLM planner; ``load_prompt(name)`` returns (text, version)."""

from __future__ import annotations

import re
from functools import cache
from pathlib import Path

PROMPT_DIR = Path(__file__).parent


@cache
def load_prompt(name: str) -> tuple[str, str]:
    path = PROMPT_DIR / f"{name}.md"
    if not path.is_file():
        raise FileNotFoundError(f"no prompt file {path}")
    text = path.read_text()
    m = re.match(r"<!--.*?version\s+(\S+)\s*-->\s*", text)
    return (text[m.end():] if m else text).strip(), (m.group(1) if m else "0")
