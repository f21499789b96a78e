"""The dashboard in a real browser (Debian's headless Chromium, driven by Playwright) against a real stack on the
reference backends: sign-in, the submit form, a job followed live to `succeeded` through a dropped connection, its
imagined video, keyframe strip and 3D paths, and a second job cancelled from its page.

The browser reaches the coordinator through a loopback proxy (`proxy.DropProxy`) so the test can cut every live
connection mid-job. Set SM_UI_SCREENSHOTS=docs to write the README's screenshots there.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import httpx
import pytest
from supermimic.client import parse_sse
from supermimic.service import SERVICE_TOKEN_HEADER
from supermimic.stack import DEMO_CACHE, ROOT, Stack, free_port, write_task_prefix

from .proxy import DropProxy

pytestmark = pytest.mark.slow

API_KEY = "ui-test-key"
CHROMIUM = "/usr/bin/chromium"
LAUNCH_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
               "--disable-background-networking", "--disable-component-update", "--disable-sync"]
JOB_TIMEOUT_MS = 300_000
BEARER = {"Authorization": f"Bearer {API_KEY}"}



def poll(page, expression: str, timeout_s: float = 30.0, interval_s: float = 0.2):
    """Evaluate ``expression`` until it is truthy (the page's CSP forbids eval, so wait_for_function cannot run)."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = page.evaluate(expression)
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"not true after {timeout_s} s: {expression} (last: {value!r})")
        time.sleep(interval_s)


# ---------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def short_task(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_task_prefix("meal_prep", 2, tmp_path_factory.mktemp("task"))


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory, short_task: Path):
    s = Stack(tmp_path_factory.mktemp("ui-stack"), free_port(), str(short_task), {}, port_offset=4000)
    with s.running(API_KEY, 240):
        yield s


@pytest.fixture(scope="module")
def demo_video(short_task: Path) -> Path:
    from sm_robot.demo.render import cached_demo

    return Path(cached_demo(str(short_task), 3, DEMO_CACHE).video_path)


@pytest.fixture(scope="module")
def proxy(stack: Stack):
    p = DropProxy(int(stack.url("coordinator").rsplit(":", 1)[1]))
    yield p
    p.close()


@pytest.fixture(scope="module")
def browser_context(tmp_path_factory: pytest.TempPathFactory):
    if not Path(CHROMIUM).exists():
        pytest.fail(f"{CHROMIUM} is missing: run `make setup` (it installs Debian's chromium)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        context = pw.chromium.launch_persistent_context(
            str(tmp_path_factory.mktemp("chromium-profile")), executable_path=CHROMIUM, args=LAUNCH_ARGS,
            headless=True, viewport={"width": 1280, "height": 800})
        try:
            yield context
        finally:
            context.close()


@pytest.fixture(scope="module")
def page(browser_context, proxy: DropProxy):
    page = browser_context.pages[0] if browser_context.pages else browser_context.new_page()
    page.errors = []
    page.on("pageerror", lambda exc: page.errors.append(str(exc)))
    # a chart that failed to draw says so in its panel and logs "chart <id>: ..."
    page.on("console", lambda m: page.errors.append(m.text) if m.type == "error" and m.text.startswith("chart ") else None)
    # The first load of the chart library is cut, as a dropped connection mid-download cuts it: the page tries again
    # (every chart test below fails if it does not), and says "not installed" only when the server says so.
    page.vendor_loads = []

    def cut_first(route) -> None:
        page.vendor_loads.append(route.request.resource_type)
        if len(page.vendor_loads) == 1:
            route.abort("connectionreset")
        else:
            route.continue_()

    page.route("**/ui/vendor/plotly.min.js", cut_first)
    page.goto(proxy.url + "/")
    page.wait_for_selector("#sign-in")
    return page


@pytest.fixture(scope="module")
def http(stack: Stack):
    with httpx.Client(base_url=stack.url("coordinator"), headers=BEARER, timeout=60) as client:
        yield client


@pytest.fixture(scope="module")
def shots(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    out = [tmp_path_factory.mktemp("shots")]
    if os.environ.get("SM_UI_SCREENSHOTS"):
        out.append(ROOT / os.environ["SM_UI_SCREENSHOTS"])
    return out


def reset_scene(stack: Stack, task: Path, seed: int) -> None:
    r = httpx.post(f"{stack.url('robot')}/v1/reset", json={"task": str(task), "seed": seed, "scene": "robot"},
                   headers={SERVICE_TOKEN_HEADER: stack.service_token}, timeout=60)
    assert r.status_code == 200, r.text


def all_events(http: httpx.Client, job_id: str) -> list[dict]:
    with http.stream("GET", f"/v1/jobs/{job_id}/events", timeout=60) as resp:
        assert resp.status_code == 200
        return list(parse_sse(resp.iter_lines()))


# ---------------------------------------------------------------- sign-in and the form


def test_wrong_key_shows_the_api_message_and_sets_no_cookie(page, browser_context, stack: Stack) -> None:
    expected = httpx.post(f"{stack.url('coordinator')}/ui/session", json={"key": "not-the-key"}).json()
    page.fill("#api-key", "not-the-key")
    page.click("#sign-in button[type=submit]")
    page.wait_for_selector("#api-key-error:not(:empty)")
    assert page.text_content("#api-key-error") == expected["message"]
    assert not [c for c in browser_context.cookies() if c["name"] == "sm_session"]


def test_key_signs_in_once_as_an_httponly_cookie(page, browser_context, proxy: DropProxy) -> None:
    page.fill("#api-key", API_KEY)
    page.click("#sign-in button[type=submit]")
    page.wait_for_selector("#jobs")
    (cookie,) = [c for c in browser_context.cookies() if c["name"] == "sm_session"]
    assert cookie["httpOnly"] and cookie["sameSite"] == "Strict" and cookie["expires"] == -1  # ends with the browser
    assert API_KEY not in cookie["value"] and API_KEY not in page.url
    assert page.evaluate("document.cookie") == ""  # scripts cannot read it
    # a reload keeps the session: the key is not asked again
    page.reload()
    page.wait_for_selector("#jobs")
    # the cookie stands for the key on /v1, but a state-changing call must carry the session's CSRF token
    denied = page.request.post(f"{proxy.url}/v1/jobs", multipart={"setting": "video"})
    assert denied.status == 403 and denied.json()["code"] == "csrf_failed"


def test_bad_upload_shows_the_api_message_next_to_the_video_field(page, http: httpx.Client, tmp_path: Path) -> None:
    bad = tmp_path / "not-a-video.mp4"
    bad.write_bytes(b"this is not a video")
    expected = http.post("/v1/jobs", data={"setting": "video"},
                         files={"video": (bad.name, bad.read_bytes(), "video/mp4")}).json()
    assert expected["code"] == "invalid_video"
    page.goto(page.url.split("#")[0] + "#/submit")
    page.wait_for_selector("#submit-form")
    page.set_input_files("#f-video", str(bad))
    page.click("#submit-job")
    page.wait_for_selector('.field.invalid[data-field="video"] #error-video:not(:empty)')
    assert page.text_content("#error-video") == expected["message"]
    # an option out of its bounds: the API's message, next to that option
    page.click("#submit-form summary")
    page.fill("#f-options\\.max_attempts_per_subtask", "99")
    page.click("#submit-job")
    page.wait_for_selector("#error-options\\.max_attempts_per_subtask:not(:empty)")
    message = page.text_content("#error-options\\.max_attempts_per_subtask")
    assert message.startswith("options.max_attempts_per_subtask:"), message
    page.fill("#f-options\\.max_attempts_per_subtask", "")


# ---------------------------------------------------------------- a job, live, through a dropped connection


@pytest.fixture(scope="module")
def finished_job(page, stack: Stack, short_task: Path, demo_video: Path, proxy: DropProxy, http: httpx.Client) -> dict:
    """Submit the demo through the form, follow the job page to its end; midway, cut every connection and keep the
    event stream refused for a few seconds while the job goes on."""
    reset_scene(stack, short_task, 1000)
    page.goto(page.url.split("#")[0] + "#/submit")
    page.wait_for_selector("#submit-form")
    page.set_input_files("#f-video", str(demo_video))
    streams: list[dict] = []  # the headers of every request for the job's event stream, from the first one on
    page.on("request", lambda r: streams.append(r.headers) if r.url.endswith("/events") else None)
    page.click("#submit-job")
    page.wait_for_selector("#job-page")
    job_id = page.url.rsplit("/", 1)[1]
    page.evaluate("window.__smSameDocument = true")  # gone if the page reloads
    page.wait_for_selector('#event-log tr[data-type="stage_finished"]', timeout=JOB_TIMEOUT_MS)
    page.route("**/events*", lambda route: route.abort())
    cut = proxy.drop_all()
    page.wait_for_selector('#conn[data-state="reconnecting"]', timeout=15_000)
    seq_at_drop = int(page.get_attribute("#event-summary", "data-last-seq"))
    id_at_drop = page.get_attribute(f'#event-log tr[data-seq="{seq_at_drop}"]', "data-id")
    time.sleep(4.0)  # the job goes on; its events wait in the stream
    page.unroute("**/events*")
    page.wait_for_selector("#job-status[data-status=succeeded], #job-status[data-status=failed]",
                           timeout=JOB_TIMEOUT_MS)
    page.wait_for_selector('#conn[data-state="ended"]', timeout=30_000)
    job = http.get(f"/v1/jobs/{job_id}").json()
    return {"id": job_id, "job": job, "cut": cut, "seq_at_drop": seq_at_drop, "id_at_drop": id_at_drop,
            "streams": streams,
            "same_document": page.evaluate("window.__smSameDocument === true")}


def test_job_page_reaches_succeeded_live_without_a_reload(page, finished_job: dict) -> None:
    job = finished_job["job"]
    assert job["status"] == "succeeded", (job.get("error"), [(s["status"], s.get("reason")) for s in job["subtasks"]])
    assert finished_job["same_document"], "the page reloaded"
    assert page.get_attribute("#job-status", "data-status") == "succeeded"
    assert page.text_content("#job-result") == "verified 2 of 2 subtasks"
    assert page.locator("#subtasks-table tbody tr").count() == 2
    assert page.vendor_loads[0] == "script" and len(page.vendor_loads) >= 2, page.vendor_loads  # cut, then again
    assert page.errors == []


def test_dropped_connection_resumes_and_misses_no_event(page, finished_job: dict, http: httpx.Client) -> None:
    assert finished_job["cut"] > 0
    server = [int(e["data"]["seq"]) for e in all_events(http, finished_job["id"])]
    shown = [int(s) for s in page.eval_on_selector_all("#event-log tr[data-seq]", "rows => rows.map(r => r.dataset.seq)")]
    assert shown == list(range(1, len(shown) + 1)), "the page's events have a gap or a repeat"
    assert shown == server
    assert finished_job["seq_at_drop"] < len(shown)  # events came after the drop, and the page has them all
    # it resumed: each reconnect asked for the events after the last one it had, none from the start again
    first, *again = [h.get("last-event-id") for h in finished_job["streams"]]
    assert first is None and again and all(again), finished_job["streams"]
    assert finished_job["id_at_drop"] in again
    assert page.get_attribute("#event-summary", "data-gaps") == "0"
    assert int(page.get_attribute("#event-summary", "data-reconnects")) >= 1


def test_imagined_video_plays_in_the_page(page, finished_job: dict) -> None:
    page.locator("video.imagined").first.scroll_into_view_if_needed()
    states = poll(page, """(() => { const v = [...document.querySelectorAll('video.imagined')];
        return v.length && v.every(x => x.readyState >= 2 && x.duration > 0)
          && v.map(x => [x.id, x.readyState, x.duration]); })()""", timeout_s=30)
    assert len(states) == finished_job["job"]["attempts"]
    assert page.evaluate("document.querySelector('video.imagined').play().then(() => true)")


def test_keyframe_strip_has_one_thumbnail_per_keyframe(page, finished_job: dict, http: httpx.Client) -> None:
    keyframes = http.get(f"/v1/jobs/{finished_job['id']}/artifacts/keyframes.json").json()
    assert keyframes["indices"]
    assert page.locator("#kf-strip img").count() == len(keyframes["indices"])
    frames = [int(f) for f in page.eval_on_selector_all("#kf-strip figure", "f => f.map(x => x.dataset.frame)")]
    assert frames == keyframes["indices"]
    poll(page, "[...document.querySelectorAll('#kf-strip img')].every(i => i.complete && i.naturalWidth > 0)")


def test_path_plot_has_a_trace_per_attempt(page, finished_job: dict, http: httpx.Client) -> None:
    names = http.get(f"/v1/jobs/{finished_job['id']}/artifacts").json()["artifacts"]
    attempts = sorted(n.removesuffix("-attempt.json") for n in names if n.endswith("-attempt.json"))
    assert len(attempts) == finished_job["job"]["attempts"] >= 2
    traces = page.evaluate("""document.getElementById('path-plot').data
        .filter(t => t.meta && t.meta.kind === 'refined').map(t => [t.meta.attempt, t.x.length])""")
    assert sorted(a for a, _ in traces) == attempts
    assert all(n >= 2 for _, n in traces)
    assert page.evaluate("document.getElementById('path-plot').data.some(t => t.meta && t.meta.kind === 'cloud')")


# ---------------------------------------------------------------- cancel


def test_cancel_a_second_job_from_its_page(page, finished_job: dict, demo_video: Path, http: httpx.Client) -> None:
    r = http.post("/v1/jobs", data={"setting": "video"},
                  files={"video": (demo_video.name, demo_video.read_bytes(), "video/mp4")})
    assert r.status_code == 202, r.text
    job_id = r.json()["id"]
    page.goto(page.url.split("#")[0] + f"#/jobs/{job_id}")
    page.wait_for_selector("#cancel:not([disabled])")
    page.click("#cancel")
    page.wait_for_selector("#job-status[data-status=cancelled]", timeout=120_000)
    assert http.get(f"/v1/jobs/{job_id}").json()["status"] == "cancelled"
    assert page.locator('#event-log tr[data-type="job_finished"]').count() == 1
    assert page.errors == []


# ---------------------------------------------------------------- looks (last: the list then holds both jobs)


def test_layout_holds_at_laptop_and_desktop_sizes(page, finished_job: dict, shots: list[Path]) -> None:
    """No horizontal overflow at 1280x800 or 1920x1080; the screenshots the README shows."""
    base = page.url.split("#")[0]
    for width, height in ((1280, 800), (1920, 1080)):
        page.set_viewport_size({"width": width, "height": height})
        for route, name in (("#/", "jobs"), (f"#/jobs/{finished_job['id']}", "job")):
            page.goto(base + route)
            page.wait_for_selector("#jobs tbody tr[data-job]" if name == "jobs" else '#conn[data-state="ended"]')
            if name == "job":
                poll(page, "[...document.querySelectorAll('video.imagined')].every(v => v.readyState >= 2)")
                page.wait_for_selector("#path-plot .main-svg")
                time.sleep(1.0)  # Plotly's resize after the viewport change
            overflow = page.evaluate("document.documentElement.scrollWidth - window.innerWidth")
            assert overflow <= 0, (width, name, overflow)
            # the laptop's size goes to the README's folder too; both to the test's own
            for folder in shots if width == 1280 else shots[:1]:
                folder.mkdir(parents=True, exist_ok=True)
                page.screenshot(path=str(folder / f"dashboard-{name}-{width}.png" if width != 1280 else
                                         folder / f"dashboard-{name}.png"), full_page=name == "job")
    page.set_viewport_size({"width": 1280, "height": 800})
