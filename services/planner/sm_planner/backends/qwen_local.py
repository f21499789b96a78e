"""In-process VLM: transformers ``Qwen2_5_VLForConditionalGeneration`` from a local checkpoint folder
(``PLANNER_VLM_LOCAL_PATH``), behind the same ``ChatTransport`` as the HTTP client. No constrained decoding: the
repair loop in ``VLMPlanner.ask`` is what enforces the schema (the schema is appended to the prompt)."""

from __future__ import annotations

import base64
import io
import json
from pathlib import Path
from typing import Any

from sm_planner.backends.foundation import ChatAnswer
from sm_planner.settings import Settings


class QwenLocalChat:
    def __init__(self, settings: Settings):
        path = Path(settings.vlm_local_path or "")
        if not (path / "config.json").is_file():
            raise ValueError(f"PLANNER_VLM_LOCAL_PATH={settings.vlm_local_path!r} is not a checkpoint folder "
                             f"(no config.json)")
        self.path, self.settings = path, settings
        self.model: Any = None
        self.processor: Any = None

    def load(self) -> None:
        import torch
        from transformers import AutoProcessor, Qwen2_5_VLForConditionalGeneration

        dtype = torch.bfloat16 if torch.cuda.is_available() else torch.float32
        self.model = Qwen2_5_VLForConditionalGeneration.from_pretrained(self.path, torch_dtype=dtype,
                                                                        device_map="auto" if torch.cuda.is_available()
                                                                        else None)
        self.model.eval()
        self.processor = AutoProcessor.from_pretrained(self.path)

    def complete(self, messages: list[dict[str, Any]], schema: dict[str, Any], schema_name: str) -> ChatAnswer:
        import torch
        from PIL import Image

        if self.model is None:
            self.load()
        images, chat = [], []
        for m in messages:
            parts = m["content"] if isinstance(m["content"], list) else [{"type": "text", "text": m["content"]}]
            content = []
            for p in parts:
                if p["type"] == "image_url":
                    raw = base64.b64decode(p["image_url"]["url"].split(",", 1)[1])
                    images.append(Image.open(io.BytesIO(raw)).convert("RGB"))
                    content.append({"type": "image"})
                else:
                    content.append({"type": "text", "text": p["text"]})
            chat.append({"role": m["role"], "content": content})
        chat[-1]["content"].append({"type": "text", "text": f"JSON schema ({schema_name}): {json.dumps(schema)}"})
        prompt = self.processor.apply_chat_template(chat, tokenize=False, add_generation_prompt=True)
        inputs = self.processor(text=[prompt], images=images or None, return_tensors="pt").to(self.model.device)
        with torch.no_grad():
            out = self.model.generate(**inputs, max_new_tokens=self.settings.vlm_max_tokens, do_sample=False)
        new = out[0, inputs["input_ids"].shape[1]:]
        text = self.processor.decode(new, skip_special_tokens=True)
        return ChatAnswer(text, int(inputs["input_ids"].shape[1]), int(new.shape[0]))
