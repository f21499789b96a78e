"""Standalone: N jobs one after another through ONE worker process on a local stack; the worker logs its RSS before
and after malloc_trim when idle (worker.ProcessMemory); this script also samples the worker's RSS while idle."""
import json, sys, time, os
from pathlib import Path
import httpx
from supermimic.stack import ROOT, Stack, ensure_secrets
from sm_robot.demo.render import cached_demo

n = int(sys.argv[1]); trim = sys.argv[2]; subtasks = int(sys.argv[3]) if len(sys.argv) > 3 else 1
deadline = time.time() + float(sys.argv[4]) * 60 if len(sys.argv) > 4 else float("inf")
key = ensure_secrets(ROOT / ".env")["SUPERMIMIC_API_KEY"]
run = Path(f"/tmp/rss_exp/run-{trim}")
import shutil; shutil.rmtree(run, ignore_errors=True)
info = cached_demo("meal_prep", 3, ROOT / ".cache" / "demos", subtasks=subtasks)
video = Path(getattr(info, "video_path", info)).read_bytes()
st = Stack(run, 6490, "meal_prep", {"COORDINATOR_WORKERS": "0", "COORDINATOR_MALLOC_TRIM": trim}, port_offset=900)
st.start(key)
def rss(pid):
    for l in open(f"/proc/{pid}/status"):
        if l.startswith("VmRSS"): return int(l.split()[1]) // 1024
try:
    st.wait_ready(400)
    st.spawn("worker", [sys.executable, "-m", "sm_coordinator", "worker", "--count", "1"])
    wpid = st.process("worker").pid
    time.sleep(20)
    print("worker idle before any job", rss(wpid), "MB", flush=True)
    h = httpx.Client(base_url=st.url("coordinator"), timeout=60, headers={"Authorization": f"Bearer {key}"})
    for i in range(n):
        if time.time() > deadline: break
        t = time.time(); peak = 0
        jid = h.post("/v1/jobs", data={"setting": "video"}, files={"video": ("d.mp4", video, "video/mp4")}).json()["id"]
        while True:
            j = h.get(f"/v1/jobs/{jid}").json()
            peak = max(peak, rss(wpid))
            if j["status"] in ("succeeded", "failed", "cancelled"): break
            time.sleep(1)
        time.sleep(5)
        print(f"job {i}: {j['status']} {(j.get('error') or {}).get('code')} {time.time()-t:.0f} s, peak {peak} MB, idle {rss(wpid)} MB", flush=True)
finally:
    st.stop()
for line in (run / "logs" / "worker.log").read_text().splitlines():
    if "idle memory" in line: print(line)
