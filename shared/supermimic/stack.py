"""Local stack launcher behind ``make run``: redis-server (AOF) and the five services as local processes.

``python -m supermimic.stack up`` starts everything, waits for every ``/readyz``, prints where each service listens,
and keeps running until Ctrl-C, when it stops every process it started (each runs in its own process group, so
nothing is left behind). ``--then CMD`` runs a command once the stack is ready (``make run`` uses it to submit the
demo job) and keeps the stack up afterwards.
"""

from __future__ import annotations

import argparse
import faulthandler
import os
import secrets
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[2]
# One demo cache for every stack and test of this checkout: a demo of (task content, seed) is rendered once, ever.
DEMO_CACHE = Path(os.environ.get("SUPERMIMIC_DEMO_CACHE", ROOT / ".cache" / "demos"))


@dataclass(frozen=True)
class ServiceSpec:
    name: str
    module: str
    port: int

    def url(self, port_offset: int = 0) -> str:
        return f"http://127.0.0.1:{self.port + port_offset}"


SERVICES = (
    ServiceSpec("robot", "sm_robot", 8004),
    ServiceSpec("perception", "sm_perception", 8003),
    ServiceSpec("videogen", "sm_videogen", 8002),
    ServiceSpec("planner", "sm_planner", 8001),
    ServiceSpec("coordinator", "sm_coordinator", 8000),
)


LOCAL_SECRETS = ("SUPERMIMIC_API_KEY", "SM_SERVICE_TOKEN", "SM_REDIS_PASSWORD")


def ensure_secrets(env_file: Path) -> dict[str, str]:
    """The local secrets, read from the ignored ``.env`` and generated there on first use: the API key clients
    present, the internal service token and the Redis password (``docker compose`` reads the same file)."""
    found: dict[str, str] = {}
    if env_file.exists():
        for line in env_file.read_text().splitlines():
            name, sep, value = line.partition("=")
            if sep and name.strip() in LOCAL_SECRETS and value.strip():
                found[name.strip()] = value.strip()
    missing = [n for n in LOCAL_SECRETS if n not in found]
    if missing:
        with env_file.open("a") as fh:
            for name in missing:
                found[name] = ("sm-" if name == "SUPERMIMIC_API_KEY" else "") + secrets.token_urlsafe(24)
                fh.write(f"{name}={found[name]}\n")
        env_file.chmod(0o600)
    return found


class Stack:
    def __init__(
        self, run_dir: Path, redis_port: int, task: str, env_overrides: dict[str, str], port_offset: int = 0,
        service_token: str | None = None, redis_password: str | None = None, redis_fsync: str = "everysec",
        replicas: dict[str, int] | None = None, robots: int = 1,
    ):
        """``replicas``: processes per service (the coordinator, planner, videogen, perception), behind HAProxy at
        the service's port when more than one; ``robots``: simulated arms, each its own robot service."""
        self.run_dir, self.redis_port, self.task = run_dir, redis_port, task
        self.replicas, self.robots = dict(replicas or {}), robots
        if self.replicas.get("robot", 1) != 1:
            raise ValueError("the robot service runs as one process per arm: ask for more arms with robots=N")
        self.env_overrides, self.port_offset = env_overrides, port_offset
        # Internal calls carry the token, and Redis wants its password, even on a developer's machine.
        self.service_token = service_token or secrets.token_urlsafe(24)
        self.redis_password = redis_password or secrets.token_urlsafe(24)
        self.redis_fsync = redis_fsync
        self.procs: list[tuple[str, subprocess.Popen]] = []
        self._launch: dict[str, tuple[list[str], dict[str, str]]] = {}  # name -> (argv, env), to restart it
        self.env: dict[str, str] = {}
        (run_dir / "logs").mkdir(parents=True, exist_ok=True)

    def _spawn(self, name: str, argv: list[str], env: dict[str, str]) -> None:
        log = (self.run_dir / "logs" / f"{name}.log").open("ab")
        proc = subprocess.Popen(argv, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True, cwd=ROOT)
        self.procs = [(n, p) for n, p in self.procs if n != name] + [(name, proc)]
        self._launch[name] = (argv, env)

    def spawn(self, name: str, argv: list[str]) -> None:
        """Another process with the stack's environment (a worker, say), stopped with the stack."""
        self._spawn(name, argv, self.env)

    def process(self, name: str) -> subprocess.Popen:
        return next(p for n, p in self.procs if n == name)

    def kill(self, name: str) -> None:
        """SIGKILL one process (its whole group): no clean-up, as in a crash."""
        proc = self.process(name)
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait()

    def restart(self, name: str, env: dict[str, str] | None = None) -> None:
        """Start ``name`` again with its command and environment; ``env`` overrides some of it from now on."""
        argv, own = self._launch[name]
        self._spawn(name, argv, {**own, **(env or {})})

    @contextmanager
    def running(self, api_key: str, timeout_s: float = 240.0) -> Iterator[Stack]:
        """Started and ready for the block, stopped after it (also when it fails)."""
        self.start(api_key)
        try:
            self.wait_ready(timeout_s)
            yield self
        finally:
            self.stop()

    def replica_urls(self, service: str) -> dict[str, str]:
        """Process name -> URL of each process serving ``service``: its replicas, or for the robot its arms."""
        spec = next(s for s in SERVICES if s.name == service)
        base = spec.port + self.port_offset
        if service == "robot":
            return {("robot" if k == 1 else f"robot-{k}"): f"http://127.0.0.1:{base + 10 * (k - 1)}"
                    for k in range(1, self.robots + 1)}
        n = self.replicas.get(service, 1)
        if n == 1:
            return {service: f"http://127.0.0.1:{base}"}
        return {f"{service}-{i}": f"http://127.0.0.1:{base + 10 * i}" for i in range(1, n + 1)}

    @property
    def balanced(self) -> list[str]:
        return [s.name for s in SERVICES if s.name != "robot" and self.replicas.get(s.name, 1) > 1]

    def start(self, api_key: str) -> None:
        redis = shutil.which("redis-server")
        if redis is None:
            raise SystemExit("redis-server is not installed: run `make setup` as root, or `apt-get install redis-server`")
        redis_dir = self.run_dir / "redis"
        redis_dir.mkdir(parents=True, exist_ok=True)
        self._spawn(
            "redis",
            [redis, "--port", str(self.redis_port), "--bind", "127.0.0.1", "--dir", str(redis_dir),
             "--appendonly", "yes", "--appendfsync", self.redis_fsync, "--requirepass", self.redis_password],
            dict(os.environ),
        )
        if self.balanced:
            self._start_balancer()
        env = dict(os.environ)
        env.setdefault("MUJOCO_GL", "egl")
        artifacts = str(self.run_dir / "artifacts")
        env.update(
            {
                "PYTHONUNBUFFERED": "1",
                "ROBOT_TASK": self.task,
                "COORDINATOR_REDIS_URL": self.redis_url,
                "SM_SERVICE_TOKEN": self.service_token,
                "COORDINATOR_API_KEYS": api_key,
                "COORDINATOR_ARTIFACT_ROOT": artifacts,
                "SM_BLOB_ROOTS": artifacts,  # the services read the media the coordinator sends by reference here
                "VIDEOGEN_RESULTS_DIR": str(self.run_dir / "videogen"),
                # generations in Redis and videos in the artifact root, as deployed (distributed.py)
                "VIDEOGEN_REDIS_URL": self.redis_url,
                "VIDEOGEN_ARTIFACT_ROOT": artifacts,
                "ROBOT_FENCE_PATH": str(self.run_dir / "robot-fence.json"),
                "ROBOT_DEMO_CACHE": str(DEMO_CACHE),
            }
        )
        for spec in SERVICES:
            env[f"COORDINATOR_{spec.name.upper()}_URL"] = spec.url(self.port_offset)
        if self.robots > 1:
            env["COORDINATOR_ROBOTS"] = ",".join(f"arm{k}={url}" for k, url in
                                                 enumerate(self.replica_urls("robot").values(), start=1))
        env.update(self.env_overrides)
        self.env = env
        for spec in SERVICES:
            for k, (name, url) in enumerate(self.replica_urls(spec.name).items(), start=1):
                own = dict(env, **{f"{spec.name.upper()}_PORT": url.rsplit(":", 1)[1]})
                if spec.name == "robot" and k > 1:
                    own["ROBOT_FENCE_PATH"] = str(self.run_dir / f"robot-fence-{k}.json")  # another arm
                self._spawn(name, [sys.executable, "-m", spec.module], own)

    def _start_balancer(self) -> None:
        """HAProxy on loopback, round-robin over each replicated service's replicas at the service's own port."""
        haproxy = shutil.which("haproxy")
        if haproxy is None:
            raise SystemExit("haproxy is not installed: run `make setup` as root, or `apt-get install haproxy`")
        frontends = {name: (int(self.url(name).rsplit(":", 1)[1]),
                            [int(u.rsplit(":", 1)[1]) for u in self.replica_urls(name).values()])
                     for name in self.balanced}
        config = self.run_dir / "haproxy.cfg"
        config.write_text(haproxy_config(frontends, self.run_dir / "haproxy.sock"))
        self._spawn("haproxy", [haproxy, "-db", "-f", str(config)], dict(os.environ))

    def balancer_stats(self) -> dict[str, dict[str, int]]:
        """Per frontend, the responses HAProxy sent its clients by class (``2xx`` ... ``5xx``) and its requests."""
        import csv
        import socket

        with socket.socket(socket.AF_UNIX) as sock:
            sock.connect(str(self.run_dir / "haproxy.sock"))
            sock.sendall(b"show stat\n")
            raw = b""
            while chunk := sock.recv(65536):
                raw += chunk
        rows = csv.DictReader(raw.decode().lstrip("# ").splitlines())
        return {row["pxname"]: {k: int(row[f"hrsp_{k}"] or 0) for k in ("1xx", "2xx", "3xx", "4xx", "5xx")}
                | {"requests": int(row["req_tot"] or 0)} for row in rows if row["svname"] == "FRONTEND"}

    @property
    def redis_url(self) -> str:
        return f"redis://:{self.redis_password}@127.0.0.1:{self.redis_port}/0"

    def url(self, service: str) -> str:
        """Where a client reaches ``service``: its balancer when it has replicas, else its one process."""
        return next(s for s in SERVICES if s.name == service).url(self.port_offset)

    def endpoints(self) -> dict[str, str]:
        """Every HTTP endpoint to wait for: each process, and each balanced service's balancer."""
        found = {name: url for spec in SERVICES for name, url in self.replica_urls(spec.name).items()}
        return found | {f"{name} (balancer)": self.url(name) for name in self.balanced}

    def wait_ready(self, timeout_s: float) -> dict[str, float]:
        t0 = time.monotonic()
        ready: dict[str, float] = {}
        endpoints = self.endpoints()
        with httpx.Client(timeout=2.0) as client:
            while len(ready) < len(endpoints):
                for name, url in endpoints.items():
                    if name in ready:
                        continue
                    try:
                        if client.get(f"{url}/readyz").status_code == 200:
                            ready[name] = time.monotonic() - t0
                            print(f"  ready  {name:<22} {url}  ({ready[name]:.1f} s)", flush=True)
                    except httpx.HTTPError:
                        pass
                for name, proc in self.procs:
                    if proc.poll() is not None:
                        log = self.run_dir / "logs" / f"{name}.log"
                        tail = log.read_text(errors="replace").splitlines()[-15:] if log.exists() else []
                        raise SystemExit(f"{name} exited with code {proc.returncode}; last log lines:\n" + "\n".join(tail))
                if time.monotonic() - t0 > timeout_s:
                    missing = [n for n in endpoints if n not in ready]
                    raise SystemExit(f"not ready after {timeout_s:.0f} s: {', '.join(missing)} (see {self.run_dir}/logs)")
                time.sleep(0.25)
        return ready

    def stop(self) -> None:
        for _name, proc in reversed(self.procs):
            if proc.poll() is None:
                try:
                    os.killpg(proc.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + 10
        for _name, proc in reversed(self.procs):
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()


def free_port() -> int:
    """A TCP port free on loopback now (for a stack or a server started next to another one)."""
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def write_task_prefix(task: str, steps: int, folder: Path) -> Path:
    """A task file holding the first ``steps`` steps of the bundled task ``task`` (a short job of a real task)."""
    import yaml

    spec = yaml.safe_load((ROOT / f"services/robot/sm_robot/tasks/{task}.yaml").read_text())
    spec["name"] = f"{task}_first_{steps}"
    spec["sequence"] = spec["sequence"][:steps]
    path = folder / f"{spec['name']}.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


def haproxy_config(frontends: dict[str, tuple[int, list[int]]], stats_socket: Path) -> str:
    """Round-robin on loopback: ``name -> (port, replica ports)``. A replica is taken out after two failed /readyz
    checks; a request whose connection a dead replica refused, or that got an empty answer, goes to another one."""
    lines = ["global", "  maxconn 2000", f"  stats socket {stats_socket} mode 600 level user",
             "  log stdout format raw local0", "defaults", "  log global", "  option httplog", "  mode http", "  timeout connect 2s", "  timeout client 300s", "  timeout server 300s",
             "  retries 3", "  option redispatch 1", "  retry-on conn-failure empty-response"]
    for name, (port, replicas) in frontends.items():
        lines += [f"frontend {name}", f"  bind 127.0.0.1:{port}", f"  default_backend {name}-replicas",
                  f"backend {name}-replicas", "  balance roundrobin", "  option httpchk GET /readyz"]
        lines += [f"  server {name}-{i} 127.0.0.1:{p} check inter 1s fall 2 rise 1"
                  for i, p in enumerate(replicas, start=1)]
    return "\n".join(lines) + "\n"


def _interrupt(signum: int, _frame: object) -> None:
    raise KeyboardInterrupt


def stop_on_signals() -> None:
    """Ctrl-C and SIGTERM both raise ``KeyboardInterrupt`` in the main thread, whatever SIGINT was left as, so a
    long-running command (the stack, the bench) takes its one clean-up path on either. A shell without job control
    starts background commands (``make test &``, ``nohup``) with SIGINT ignored, which Python keeps: the stack never
    stopped on Ctrl-C there, and a bench ignored it and, on SIGTERM, left its stacks running."""
    signal.signal(signal.SIGINT, _interrupt)
    signal.signal(signal.SIGTERM, _interrupt)


def demo_job(task: str, seed: int, setting: str, robot_url: str, token: str | None) -> int:
    """Have the simulated robot render a human demo of ``task`` in its analogous demo scene, and submit it, following
    its progress."""
    from supermimic.demos import fetch_demo

    t0 = time.monotonic()
    print(f"rendering a human demonstration of {task} (demo scene, seed {seed}) on the robot at {robot_url} ...",
          flush=True)
    video = ROOT / ".run" / f"demo_{Path(task).stem}_seed{seed}.mp4"
    video.parent.mkdir(parents=True, exist_ok=True)
    video.write_bytes(fetch_demo(robot_url, task, seed, token=token))
    print(f"  demo video: {video} ({time.monotonic() - t0:.1f} s)", flush=True)
    cli = [sys.executable, "-m", "sm_coordinator.cli", "submit", str(video), "--setting", setting, "--watch"]
    return subprocess.call(cli, cwd=ROOT)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m supermimic.stack")
    sub = parser.add_subparsers(dest="cmd", required=True)
    demo = sub.add_parser("demo", help="render a human demo of a task and submit it to a running stack")
    demo.add_argument("--task", default=os.environ.get("TASK", "meal_prep"))
    demo.add_argument("--seed", type=int, default=3)
    demo.add_argument("--setting", default="video")
    demo.add_argument("--robot-url", default=os.environ.get("SUPERMIMIC_ROBOT_URL", SERVICES[0].url()),
                      help="the simulated robot service that renders the demo")
    sub.add_parser("secrets", help="write the local secrets to the ignored .env if missing (compose reads it)")
    up = sub.add_parser("up", help="start redis and the five services, wait until ready")
    up.add_argument("--task", default=os.environ.get("TASK", "meal_prep"))
    up.add_argument("--redis-port", type=int, default=int(os.environ.get("REDIS_PORT", "6390")))
    up.add_argument("--run-dir", type=Path, default=ROOT / ".run")
    up.add_argument("--timeout", type=float, default=180.0)
    up.add_argument("--port-offset", type=int, default=0, help="add this to every service port")
    up.add_argument("--then", default=None, help="shell command to run once everything is ready")
    up.add_argument("--exit-after", action="store_true", help="stop the stack after --then finishes")
    up.add_argument("--replicas", default="", help="processes per service behind HAProxy, e.g. "
                    "videogen=2,perception=2,coordinator=2")
    up.add_argument("--robots", type=int, default=1, help="simulated arms, one robot service each")
    args = parser.parse_args(argv)
    if args.cmd == "demo":
        token = os.environ.get("SM_SERVICE_TOKEN") or ensure_secrets(ROOT / ".env")["SM_SERVICE_TOKEN"]
        return demo_job(args.task, args.seed, args.setting, args.robot_url, token)
    if args.cmd == "secrets":
        written = ensure_secrets(ROOT / ".env")
        print(f"{ROOT / '.env'} holds {', '.join(sorted(written))} (mode 600)")
        return 0

    local = ensure_secrets(ROOT / ".env")
    api_key = local["SUPERMIMIC_API_KEY"]
    replicas = {name: int(n) for name, _, n in (item.partition("=") for item in args.replicas.split(",") if item)}
    stack = Stack(args.run_dir, args.redis_port, args.task, {}, port_offset=args.port_offset,
                  service_token=local["SM_SERVICE_TOKEN"], redis_password=local["SM_REDIS_PASSWORD"],
                  replicas=replicas, robots=args.robots)

    stop_on_signals()
    # ``kill -USR1 <pid>`` prints every thread's stack: where a stack that does not stop is stuck
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    rc = 0
    try:
        t0 = time.monotonic()
        print(f"starting redis (AOF, port {args.redis_port}) and {len(stack.endpoints())} service processes on the "
              "reference backends ...", flush=True)
        stack.start(api_key)
        stack.wait_ready(args.timeout)
        print(f"all services ready in {time.monotonic() - t0:.1f} s; logs in {args.run_dir}/logs", flush=True)
        print(f"API key (stored in .env): export SUPERMIMIC_API_KEY={api_key}", flush=True)
        print(f"  curl -H \"Authorization: Bearer $SUPERMIMIC_API_KEY\" {stack.url('coordinator')}/v1/jobs", flush=True)
        if args.then:
            env = dict(os.environ, SUPERMIMIC_API_KEY=api_key, SUPERMIMIC_URL=stack.url("coordinator"), TASK=args.task,
                       SUPERMIMIC_ROBOT_URL=stack.url("robot"), SM_SERVICE_TOKEN=stack.service_token)
            rc = subprocess.call(args.then, shell=True, env=env, cwd=ROOT)
            if args.exit_after:
                return rc
        print("stack is running; press Ctrl-C to stop it", flush=True)
        while True:
            for name, proc in stack.procs:
                if proc.poll() is not None:
                    print(f"{name} exited with code {proc.returncode}; stopping the stack", flush=True)
                    return 1
            time.sleep(1.0)
    except KeyboardInterrupt:
        # a second Ctrl-C (an impatient user, or make forwarding its own) must not cut the clean-up short
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        print("\nstopping ...", flush=True)
        return rc
    finally:
        # A second Ctrl-C or SIGTERM (``timeout`` and ``make`` forward theirs) must not interrupt the clean-up itself.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        stack.stop()


if __name__ == "__main__":
    sys.exit(main())
