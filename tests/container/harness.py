"""The onboard image run as on orbit, driven from the host.

:data:`RUN_FLAGS` is the exact ``docker run`` line of the deployment (the README shows it):
non-root numeric user, every capability dropped, no privilege gain, a read-only root file
system with a small ``/tmp``, no network but the container's own loopback, the onboard
computer's memory, CPU and process limits, the bundle mounted read-only, the exchange and
outbox read-write. Telemetry reaches the serve loop over localhost UDP from a sender started
with ``docker exec`` in the container's network namespace: the host bus computer's stand-in.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from collections.abc import Callable, Iterable
from pathlib import Path

#: The runtime user of the image (numeric: the mounts are owned by it on the host).
UID = 10001
#: The hardened run line, less the mounts and the image (``Agent.run`` adds them).
RUN_FLAGS = (
    "--init",  # tini as PID 1: signals forwarded, hook children reaped
    f"--user={UID}:{UID}",
    "--cap-drop=ALL",
    "--security-opt=no-new-privileges",
    "--read-only",
    "--tmpfs=/tmp:rw,noexec,nosuid,size=16m",
    "--network=none",
    "--memory=256m",
    "--memory-swap=256m",
    "--cpus=1",
    "--pids-limit=64",
    "--stop-timeout=10",
)
#: The bus computer's stand-in: JSON lines on stdin, one UDP datagram each to the serve loop.
SENDER = (
    "import socket, sys, time\n"
    "s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)\n"
    "for line in sys.stdin:\n"
    "    if line.strip():\n"
    "        s.sendto(line.strip().encode(), ('127.0.0.1', 5005))\n"
    "        time.sleep(0.003)\n"
)


def run_line(name: str, image: str, bundle: Path, exchange: Path, outbox: Path) -> list[str]:
    """The whole ``docker run`` command of the deployment (detached)."""
    return ["docker", "run", "--detach", f"--name={name}", *RUN_FLAGS,
            f"--volume={bundle}:/bundle:ro", f"--volume={exchange}:/exchange",
            f"--volume={outbox}:/outbox", image]


def own(path: Path) -> Path:
    """Give a host directory tree to the runtime user (as the satellite's uploader writes)."""
    for root, dirs, files in os.walk(path):
        for name in [*dirs, *files]:
            os.lchown(os.path.join(root, name), UID, UID)
    os.chown(path, UID, UID)
    return path


class Agent:
    """One container of the onboard image.

    Args:
        docker: The Docker client.
        image: The onboard image's tag.
        name: The container's name (removed first if it exists).
        bundle, exchange, outbox: Host directories mounted at ``/bundle`` (read-only),
            ``/exchange`` and ``/outbox``.
    """

    def __init__(self, docker: str, image: str, name: str, bundle: Path, exchange: Path,
                 outbox: Path):
        self.docker, self.image, self.name = docker, image, name
        self.bundle, self.exchange, self.outbox = bundle, exchange, outbox
        self.t = 0.0  # mission time of the last record made [s]
        self.delivered = 0  # records handed to the container's loopback

    def _docker(self, *args: str, timeout: float = 60, check: bool = True,
                **kw) -> subprocess.CompletedProcess:
        result = subprocess.run([self.docker, *args], capture_output=True, text=True,
                                timeout=timeout, **kw)
        if check and result.returncode != 0:
            raise AssertionError(f"docker {' '.join(args)}: {result.stderr.strip()}")
        return result

    def run(self, *extra: str, env: dict[str, str] | None = None, command: Iterable[str] = ()):
        """``docker run`` with the deployment's line; ``extra`` flags go before the image."""
        self.remove()
        line = run_line(self.name, self.image, self.bundle, self.exchange, self.outbox)
        flags = [*extra, *(f"--env={k}={v}" for k, v in (env or {}).items())]
        cmd = [self.docker, *line[1:-1], *flags, line[-1], *command]
        result = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
        if result.returncode != 0:
            raise AssertionError(f"{' '.join(cmd)}: {result.stderr.strip()}")
        self.wait_for(self.listening, "the serve loop's start event", timeout=60)
        return self

    def listening(self) -> bool:
        """True once the serve loop has opened its socket (its log says nothing before)."""
        state = self.state()
        if not state.get("Running"):
            raise AssertionError(f"{self.name} exited {state.get('ExitCode')}: {self.logs()}")
        top = self._docker("exec", self.name, "python", "-c",
                           "import sys; print(open('/proc/net/udp').read())", check=False)
        return ":138D " in top.stdout  # 5005 in hex, bound

    def start(self):
        """``docker start`` the same container again (a restart after a kill)."""
        self._docker("start", self.name)
        self.wait_for(self.listening, "the serve loop after a restart", timeout=60)
        return self

    def send(self, records: list[dict]) -> bool:
        """Stream records to the serve loop over localhost UDP, in order. False when the
        container died meanwhile (as a bus computer's datagrams to a dead process, lost)."""
        data = "".join(json.dumps(r) + "\n" for r in records)
        result = self._docker("exec", "-i", self.name, "python", "-c", SENDER, input=data,
                              timeout=120, check=False)
        if result.returncode != 0:
            if self.state().get("Running"):
                raise AssertionError(f"sending telemetry: {result.stderr.strip()}")
            return False
        self.delivered += len(records)
        return True

    def pump(self, n: int, make: Callable[[float], dict], step_s: float = 300.0) -> None:
        """Send ``n`` records made by ``make(time_s)``, ``step_s`` apart in mission time."""
        records = []
        for _ in range(n):
            self.t += step_s
            records.append(make(self.t))
        self.send(records)

    def state(self) -> dict:
        out = self._docker("inspect", "--format", "{{json .State}}", self.name, check=False)
        return json.loads(out.stdout) if out.returncode == 0 else {}

    def health(self) -> str:
        return (self.state().get("Health") or {}).get("Status", "")

    def logs(self) -> str:
        out = self._docker("logs", self.name, check=False)
        return out.stdout + out.stderr

    def summary(self) -> dict:
        """The counts ``flight-bundle serve`` prints when it ends (the last JSON line)."""
        lines = [x for x in self._docker("logs", self.name).stdout.splitlines() if x.startswith("{")]
        if not lines:
            raise AssertionError(f"no summary in the logs: {self.logs()}")
        return json.loads(lines[-1])

    def serve_pid(self) -> int:
        """The host PID of ``flight-bundle serve`` (the child of the container's init)."""
        init = int(self.state()["Pid"])
        children = Path(f"/proc/{init}/task/{init}/children").read_text().split()
        return int(children[0]) if children else init

    def signal_serve(self, sig: signal.Signals) -> None:
        os.kill(self.serve_pid(), sig)

    def stop(self, timeout_s: int = 10) -> float:
        """``docker stop`` (SIGTERM, then SIGKILL after ``timeout_s``); the seconds it took."""
        t0 = time.monotonic()
        self._docker("stop", f"--time={timeout_s}", self.name, timeout=timeout_s + 60)
        return time.monotonic() - t0

    def kill(self) -> None:
        """``docker kill`` (SIGKILL to the whole container)."""
        self._docker("kill", self.name)
        self.wait_for(lambda: not self.state().get("Running"), "the container to die")

    def wait_exit(self, timeout: float = 60) -> int:
        self.wait_for(lambda: not self.state().get("Running"), "the container to exit",
                      timeout=timeout)
        return int(self.state()["ExitCode"])

    def remove(self) -> None:
        self._docker("rm", "--force", "--volumes", self.name, check=False)

    def wait_for(self, cond: Callable[[], object], what: str, timeout: float = 30.0,
                 pump: Callable[[], None] | None = None):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            got = cond()
            if got:
                return got
            if pump is not None:
                pump()
            time.sleep(0.2)
        raise AssertionError(f"{self.name}: timed out waiting for {what}; logs:\n{self.logs()}")


def update_state(exchange: Path) -> dict:
    """The update watcher's committed state (``/exchange/.state/state.json``), or {}."""
    path = exchange / ".state" / "state.json"
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
