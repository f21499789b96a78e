"""Settings of the planner service, read from `PLANNER_*` environment variables.

The planner's named parameters (``AbstractionParams``, ``MatchParams``, ``VerifyParams``) are built here, in one
place: their defaults, the ``verify_*`` settings, then the overrides of ``PLANNER_PARAMS_FILE``, a YAML or JSON file
with up to three sections, each naming fields of one params object::

    abstraction: {min_hand_travel: 0.04, coverage: {diff_threshold: 35}}
    matching: {min_match_similarity: 0.3}
    verify: {still_m: 0.025}

An unknown section or field, or a value of the wrong type, is refused at start-up (the settings fail to validate),
so a sweep never runs on a typo.
"""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path
from typing import Any

import yaml
from pydantic import Field, PrivateAttr, model_validator
from supermimic.settings import ServiceSettings, service_config

from sm_planner.abstraction import AbstractionParams
from sm_planner.answers import AnswerLimits
from sm_planner.keyframes import KeyframeParams
from sm_planner.planning import MatchParams, VerifyParams

PARAMS_SECTIONS: dict[str, type] = {"abstraction": AbstractionParams, "keyframes": KeyframeParams, "matching": MatchParams,
                                     "verify": VerifyParams}
_KEYFRAME_DEFAULTS = KeyframeParams()


def _override(base: Any, values: Any, where: str) -> Any:
    """``base`` (a frozen dataclass) with the fields ``values`` names replaced, type-checked; nested dataclasses
    take a mapping. Raises ValueError naming ``where`` and the offending key."""
    if not isinstance(values, dict):
        raise ValueError(f"{where}: expected a mapping of field names to values, got {type(values).__name__}")
    fields = {f.name: f for f in dataclasses.fields(base)}
    hints = typing.get_type_hints(type(base))
    changes: dict[str, Any] = {}
    for key, value in values.items():
        if key not in fields:
            raise ValueError(f"{where}: unknown parameter {key!r}; known: {sorted(fields)}")
        current = getattr(base, key)
        at = f"{where}.{key}"
        if dataclasses.is_dataclass(current):
            changes[key] = _override(current, value, at)
            continue
        hint = hints[key]
        if isinstance(current, tuple):
            if not isinstance(value, (list, tuple)) or len(value) != len(current) or \
                    any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value):
                raise ValueError(f"{at}: expected {len(current)} numbers, got {value!r}")
            changes[key] = tuple(float(v) for v in value)
        elif hint is int:
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"{at}: expected an integer, got {value!r}")
            changes[key] = value
        elif hint is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{at}: expected a number, got {value!r}")
            changes[key] = float(value)
        else:  # every params field is a number, a tuple of numbers or a nested params object
            raise ValueError(f"{at}: cannot be set from a file")
    return dataclasses.replace(base, **changes)


def load_params_file(path: str | Path) -> dict[str, dict[str, Any]]:
    """The sections of a params file, checked against the params objects (see the module's docstring)."""
    try:
        data = yaml.safe_load(Path(path).read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise ValueError(f"params file {path} cannot be read: {exc}") from exc
    data = data or {}
    if not isinstance(data, dict):
        raise ValueError(f"params file {path}: expected sections {sorted(PARAMS_SECTIONS)}")
    for section, values in data.items():
        if section not in PARAMS_SECTIONS:
            raise ValueError(f"params file {path}: unknown section {section!r}; known: {sorted(PARAMS_SECTIONS)}")
        _override(PARAMS_SECTIONS[section](), values, f"{path}: {section}")  # validates now, at start-up
    return data

# the defaults are written once, in the params objects, with their units and reasons
_VERIFY = VerifyParams()
_ANSWER = AnswerLimits()


class Settings(ServiceSettings):
    model_config = service_config("PLANNER_")

    port: int = 8001

    # Keyframe selection (paper: mean windowed wrist speed below ε, thinned by a minimum gap).
    keyframe_window: int = Field(default=_KEYFRAME_DEFAULTS.window, ge=1, description="half window Δt, frames")
    keyframe_epsilon: float = Field(
        default=_KEYFRAME_DEFAULTS.epsilon, gt=0, description="ε as a fraction of the image diagonal per frame at 30 fps"
    )
    keyframe_min_gap: int = Field(
        default=_KEYFRAME_DEFAULTS.min_gap, ge=1,
        description="minimum frames between keyframes (0.67 s at 30 fps: no grasp-to-release or release-to-grasp of a "
                    "person's pick-and-place is shorter; a tracker's jitter on a pausing hand is)",
    )
    keyframe_max_interp_gap: int = Field(default=_KEYFRAME_DEFAULTS.max_interp_gap, ge=0, description="no-hand runs up to this long are interpolated")

    max_instruction_chars: int = Field(default=500, ge=1, description="longer instructions get 422")

    # Reference verifier / grasp choice.
    verify_margin_m: float = Field(default=_VERIFY.margin_m, ge=0, description="tolerance around a destination's opening, m")
    verify_release_margin_m: float = Field(default=_VERIFY.release_margin_m, ge=0,
                                           description="the grip point at release may lie this far outside the "
                                                       "destination's opening in x/y, m")
    verify_min_hold_width_m: float = Field(default=_VERIFY.min_hold_width_m, ge=0,
                                           description="finger opening above which something is between the "
                                                       "fingers, m")
    max_gripper_width: float = Field(default=0.085, gt=0, description="widest feasible grasp, m")
    params_file: str | None = Field(
        default=None,
        description="YAML/JSON overrides of the named parameters: sections abstraction, matching, verify (unknown "
                    "keys are refused at start-up)",
    )
    _params: dict[str, dict[str, Any]] = PrivateAttr(default_factory=dict)

    @model_validator(mode="after")
    def _load_params(self) -> Settings:
        self._params = load_params_file(self.params_file) if self.params_file else {}
        return self

    # Foundation backend: a VLM behind an OpenAI-compatible chat API (vLLM in production).
    vlm_base_url: str | None = Field(default=None, description="e.g. http://vlm:8000/v1")
    vlm_model: str = "Qwen/Qwen2.5-VL-72B-Instruct"
    vlm_api_key: str | None = None
    vlm_timeout_s: float = Field(default=120.0, gt=0)
    vlm_max_images: int = Field(default=8, ge=1, description="images per request; keyframes are subsampled to fit")
    vlm_max_repairs: int = Field(default=2, ge=0, description="re-asks (invalid or cut-off answer) before failing")
    vlm_max_tokens: int = Field(default=2048, ge=16, description="max_tokens of a question's first attempt")
    vlm_max_tokens_limit: int = Field(
        default=8192, ge=16,
        description="an answer cut off by max_tokens (finish_reason length) is asked again with twice the budget, up "
                    "to this; with the prompt it must fit the server's context (vLLM --max-model-len 32768)",
    )
    vlm_json_schema: bool = Field(
        default=True,
        description="constrain answers to the request's JSON schema: response_format json_schema over HTTP (vLLM "
                    "decodes under it), xgrammar in the in-process model",
    )
    vlm_answer_text_chars: int = Field(default=_ANSWER.text_chars, ge=8,
                                       description="maxLength of every free-text field of the answer schema, chars")
    vlm_answer_list_items: int = Field(default=_ANSWER.list_items, ge=1,
                                       description="maxItems of every list of the answer schema")
    vlm_image_max_side: int = Field(
        default=768, ge=64,
        description="images are downscaled to this longest side; the vLLM server's --mm-processor-kwargs max_pixels "
                    "is its square (589824 for 768)",
    )
    # Optional in-process VLM (transformers Qwen2.5-VL) instead of an HTTP server.
    vlm_local_path: str | None = Field(default=None, description="local Qwen2.5-VL checkpoint folder")

    def answer_limits(self) -> AnswerLimits:
        """The bounds written into every answer schema, built from these settings in this one place."""
        return AnswerLimits(text_chars=self.vlm_answer_text_chars, list_items=self.vlm_answer_list_items)

    def verify_params(self) -> VerifyParams:
        """The verifier's named tolerances, built from these settings in this one place (the params file's
        ``verify`` section wins over the ``verify_*`` settings)."""
        base = VerifyParams(margin_m=self.verify_margin_m, release_margin_m=self.verify_release_margin_m,
                            min_hold_width_m=self.verify_min_hold_width_m)
        return _override(base, self._params.get("verify", {}), "verify")

    def keyframe_params(self, **overrides: Any) -> KeyframeParams:
        """Keyframe selection's parameters: the ``keyframe_*`` settings, then the params file's ``keyframes`` section
        (smoothing, grip cue), then ``overrides`` that are not None (a request's own window, say)."""
        base = KeyframeParams(window=self.keyframe_window, epsilon=self.keyframe_epsilon, min_gap=self.keyframe_min_gap,
                              max_interp_gap=self.keyframe_max_interp_gap)
        base = _override(base, self._params.get("keyframes", {}), "keyframes")
        return dataclasses.replace(base, **{k: v for k, v in overrides.items() if v is not None})

    def abstraction_params(self) -> AbstractionParams:
        """The demo parser's named thresholds: the defaults, with the params file's ``abstraction`` section."""
        return _override(AbstractionParams(), self._params.get("abstraction", {}), "abstraction")

    def match_params(self) -> MatchParams:
        """Demo-to-scene matching's named parameters: the defaults, with the params file's ``matching`` section."""
        return _override(MatchParams(), self._params.get("matching", {}), "matching")
