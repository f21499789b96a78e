"""The `supermimic` CLI against a real coordinator: submit --watch, status, list, artifacts, cancel."""

from __future__ import annotations

from conftest import API_KEY
from sm_coordinator import cli


def test_cli_submit_watch_status_list_artifacts(coordinator, demo_mp4, tmp_path, capsys, monkeypatch):
    video = tmp_path / "demo.mp4"
    video.write_bytes(demo_mp4)
    monkeypatch.setenv("SUPERMIMIC_API_KEY", API_KEY)
    base = ["--url", coordinator.server.url]
    assert cli.main([*base, "submit", str(video), "--setting", "video", "--watch"]) == 0
    out = capsys.readouterr().out
    assert "subtasks succeeded: 2 of 2" in out and "task success: True" in out and "wall time" in out
    job_id = out.split("job ", 1)[1].split()[0]
    assert cli.main([*base, "status", job_id]) == 0
    assert "succeeded" in capsys.readouterr().out
    assert cli.main([*base, "list", "--status", "succeeded"]) == 0
    assert job_id in capsys.readouterr().out
    assert cli.main([*base, "artifacts", job_id]) == 0
    assert "keyframes.png" in capsys.readouterr().out
    target = tmp_path / "k.png"
    assert cli.main([*base, "artifacts", job_id, "--get", "keyframes.png", "-o", str(target)]) == 0
    assert target.read_bytes().startswith(b"\x89PNG")
    code = None
    try:
        cli.main([*base, "cancel", job_id])
    except SystemExit as exc:
        code = exc.code
    assert code == 1 and "job_finished" in capsys.readouterr().out
