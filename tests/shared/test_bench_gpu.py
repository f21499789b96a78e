"""``make bench-gpu``'s plumbing on the CPU: every item's real code path (random weights built from configs, the
backends' own set-up and calls, the reports) on the tests' tiny checkpoints, the orchestrator's budget, limits and
results, and its refusal without a CUDA device. The numbers it measures here mean nothing."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
from supermimic import bench_gpu

pytestmark = pytest.mark.slow


def test_every_item_runs_at_tiny_size_and_writes_the_results(tmp_path: Path) -> None:
    pytest.importorskip("diffusers")
    pytest.importorskip("xgrammar")
    # a budget no loaded CPU runs out of (the tiny default, 150 s, cut the 5B's 50 steps at 22 with a bench beside
    # it): this checks that every item runs to its end; the budget's own rules are tested below
    assert bench_gpu.main(["--tiny", "--out", str(tmp_path), "--budget-s", "1200"]) == 0
    doc = json.loads((tmp_path / "bench.json").read_text())
    items = {r["item"]: r for r in doc["items"]}
    assert list(items) == [i.name for i in bench_gpu.ITEMS] and doc["tiny"] is True
    for name, r in items.items():
        assert r["status"] == "ok", (name, r.get("error"), r.get("traceback"))
        assert {"build", r["timed"]["phase"]} <= set(r["phases"]), (name, r["phases"])
        assert r["phases"][r["timed"]["phase"]]["seconds"] > 0 and r["parameters"], name
    a14b, ti2v = items["wan-i2v-a14b"], items["wan-ti2v-5b"]
    assert a14b["model"] == "Wan2.2 I2V-A14B" and a14b["steps"] == 4 and len(a14b["step_s"]) == 4
    assert set(a14b["parameters"]) == {"transformer", "transformer_2", "text_encoder", "vae"}
    assert ti2v["model"] == "Wan2.2 TI2V-5B" and len(ti2v["step_s"]) == ti2v["steps"] == 50
    assert a14b["frames_shape"] == ti2v["frames_shape"] == [5, 64, 96, 3]
    qwen = items["qwen2.5-vl-7b"]
    assert qwen["prompt_tokens"] > qwen["image_tokens"] > 0 and qwen["completion_tokens"] >= 1
    assert items["sam2.1-hiera-large"]["ms_per_frame"] > 0 and items["depth-anything-v2-large"]["ms_per_frame"] > 0
    table = (tmp_path / "bench.md").read_text()
    assert all(f"| {name} | ok |" in table for name in items), table


def test_without_cuda_it_says_so_and_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    torch = pytest.importorskip("torch")
    if torch.cuda.is_available():
        pytest.skip("this machine has a CUDA device")
    assert bench_gpu.main([]) == 2
    assert "needs a CUDA GPU" in capsys.readouterr().err


def test_an_item_past_its_limit_is_killed_and_one_without_budget_skipped(tmp_path: Path) -> None:
    slow = bench_gpu.Item("slow", "tests.shared.bench_gpu_doubles.slow_item", budget_s=3, what="hangs")
    # the later item is owed more than the whole budget, so the first gets its own 3 s and nothing beyond
    later = bench_gpu.Item("later", "tests.shared.bench_gpu_doubles.slow_item", budget_s=1000, what="never starts")
    t0 = time.monotonic()
    killed, skipped = bench_gpu.run_items([slow, later], tmp_path, budget_s=bench_gpu.MIN_START_S + 2, tiny=True)
    assert time.monotonic() - t0 < 20
    assert killed["status"] == "timeout" and killed["measured_before_the_hang"] == 1.0, killed
    assert killed["limit_s"] == 3 and skipped["status"] == "skipped" and "budget ran out" in skipped["notes"][0]


def test_an_item_gets_what_earlier_ones_left_beyond_what_later_ones_are_owed() -> None:
    items = [bench_gpu.Item(name, "m", budget_s=b, what="") for name, b in (("a", 100), ("b", 50), ("c", 60))]
    assert bench_gpu.item_limit(items, 0, 210) == 100  # exactly its own: the later ones are owed the rest
    assert bench_gpu.item_limit(items, 1, 150) == 90  # the first finished 40 s early: those 40 s go to the next
    assert bench_gpu.item_limit(items, 1, 80) == 50 and bench_gpu.item_limit(items, 2, 40) == 40  # never beyond left
    assert bench_gpu.item_limit(items, 2, 100) == 100  # the last takes what is left
