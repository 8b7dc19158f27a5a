"""Script hooks: a signed Python script run once in a child process with a time limit.

Hooks are off unless the bundle enables them (``updates.json``: ``hooks_enabled``), and the
intake refuses a hook update unless its manifest verifies with the ground key. The child runs

* as ``python -I hook.py`` (isolated mode: no user site, no ``PYTHON*`` variables, the script's
  directory is not on ``sys.path`` beyond the script itself), in a fresh working directory,
  with an empty environment but ``PATH`` and ``HOOK_*`` variables naming the mission, the
  bundle directory (read only by convention) and the hook version;
* in its own session (process group), so a timeout kills it and everything it started;
* with resource limits where the platform has them: CPU seconds, address space, file size.

It runs in the background: the serve loop keeps cycling, and :meth:`ScriptHooks.poll` asks
between cycles. Its exit code and the head of its stdout and stderr go to the downlink.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from flight_bundle.updates.events import UpdateEvents
from flight_bundle.updates.store import SlotRef, StateFile, StateStore
from schemas.update import UpdateLimits, UpdateManifest

#: Address-space limit of a hook's child process [byte].
HOOK_MEMORY_BYTES = 1024 * 1024 * 1024
#: Largest file a hook may write [byte].
HOOK_FILE_BYTES = 16 * 1024 * 1024


@dataclass
class HookResult:
    """What a finished hook did.

    Attributes:
        returncode: Exit code (negative: killed by that signal), None when it timed out.
        timed_out: The time limit was reached and the process group was killed.
        duration_s: [s] Wall time.
        stdout: Head of its standard output (decoded, replacement characters for bad bytes).
        stderr: Head of its standard error.
    """

    returncode: int | None
    timed_out: bool
    duration_s: float
    stdout: str
    stderr: str


def _limits(cpu_s: int) -> None:  # runs in the child between fork and exec
    try:
        import resource

        resource.setrlimit(resource.RLIMIT_CPU, (cpu_s, cpu_s + 1))
        resource.setrlimit(resource.RLIMIT_AS, (HOOK_MEMORY_BYTES, HOOK_MEMORY_BYTES))
        resource.setrlimit(resource.RLIMIT_FSIZE, (HOOK_FILE_BYTES, HOOK_FILE_BYTES))
    except (ImportError, ValueError, OSError):
        pass


class HookRun:
    """One hook running in the background.

    Args:
        script: The verified ``hook.py`` (in its slot in the state directory).
        workdir: A fresh directory for the child's working directory and output files.
        timeout_s: [s] Wall-time limit.
        output_bytes: [byte] Head of each output stream kept.
        env: ``HOOK_*`` variables for the script.
    """

    def __init__(self, script: Path, workdir: Path, timeout_s: float, output_bytes: int,
                 env: dict[str, str]):
        self.timeout_s = timeout_s
        self.output_bytes = output_bytes
        workdir.mkdir(parents=True, exist_ok=True)
        self._out = workdir / "stdout.txt"
        self._err = workdir / "stderr.txt"
        child_env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), **env}
        cpu = max(1, int(timeout_s) + 1)
        self.started = time.monotonic()
        with self._out.open("wb") as out, self._err.open("wb") as err:
            self.proc = subprocess.Popen(
                [sys.executable, "-I", str(script)],
                cwd=workdir,
                env=child_env,
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=err,
                start_new_session=True,
                preexec_fn=lambda: _limits(cpu),  # noqa: PLW1509 - limits only, no locks taken
                close_fds=True,
            )

    def poll(self) -> HookResult | None:
        """The result once the hook has exited or was killed for its time limit, else None."""
        rc = self.proc.poll()
        elapsed = time.monotonic() - self.started
        timed_out = False
        if rc is None:
            if elapsed < self.timeout_s:
                return None
            self.kill()
            timed_out = True
        return HookResult(
            returncode=None if timed_out else rc,
            timed_out=timed_out,
            duration_s=round(elapsed, 3),
            stdout=self._head(self._out),
            stderr=self._head(self._err),
        )

    def kill(self) -> None:
        """Kill the hook's whole process group and reap it."""
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.proc.pid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(timeout=5)

    def _head(self, path: Path) -> str:
        try:
            with path.open("rb") as fh:
                data = fh.read(self.output_bytes + 1)
        except OSError:
            return ""
        text = data[: self.output_bytes].decode("utf-8", errors="replace")
        return text + ("...[truncated]" if len(data) > self.output_bytes else "")


class ScriptHooks:
    """At most one script hook at a time: start it, poll it between cycles, acknowledge it.

    A hook is recorded as active in ``state.json`` while it runs, so a restart that interrupts
    it is acknowledged (:meth:`restore`) and the hook is never run twice.

    Args:
        store: The state directory (the hook's slot and work directory live there).
        state: The committed state (shared with the watcher, changed in place).
        events: Where ``hook_result`` goes.
        mission: The bundle's mission name (``HOOK_MISSION``).
        bundle_source: Where the bundle was loaded from (``HOOK_BUNDLE``).
    """

    def __init__(self, store: StateStore, state: StateFile, events: UpdateEvents, mission: str,
                 bundle_source: Path):
        self.store = store
        self.state = state
        self.events = events
        self.mission = mission
        self.bundle_source = bundle_source
        self._running: tuple[HookRun, UpdateManifest, str] | None = None

    @property
    def running(self) -> bool:
        return self._running is not None

    def start(self, ref: SlotRef, manifest: UpdateManifest, limits: UpdateLimits) -> None:
        """Commit the hook as active, then start it in the background.

        Raises:
            CommitError: the state could not be committed; nothing changed, nothing started.
        """
        with self.store.transaction(self.state):
            self.state.active["hook"] = ref
            self.state.note(manifest.kind, manifest.version, ref.entry, "accepted",
                            "hook started")
            self.store.commit(self.state)
        run = HookRun(
            self.store.slots / ref.slot / "hook.py",
            self.store.root / "hooks" / f"hook-{manifest.version}",
            timeout_s=limits.hook_timeout_s, output_bytes=limits.hook_output_bytes,
            env={"HOOK_MISSION": self.mission, "HOOK_VERSION": str(manifest.version),
                 "HOOK_BUNDLE": str(self.bundle_source)},
        )
        self._running = (run, manifest, ref.entry)

    def poll(self) -> None:
        """Acknowledge the running hook once it has finished or timed out."""
        if self._running is None:
            return
        run, m, entry = self._running
        result = run.poll()
        if result is None:
            return
        self._running = None
        status = "timed_out" if result.timed_out else ("ok" if result.returncode == 0 else
                                                       "failed")
        self.state.active.pop("hook", None)
        self.state.note("hook", m.version, entry, f"hook_{status}")
        self.store.commit(self.state)
        self.store.collect(self.state)
        self.events.emit("hook_result", {
            "update": entry, "kind": "hook", "version": m.version, "status": status,
            "returncode": result.returncode, "duration_s": result.duration_s,
            "stdout": result.stdout, "stderr": result.stderr,
        })

    def restore(self) -> None:
        """At start-up: a hook still marked active was interrupted by the restart."""
        hook = self.state.active.pop("hook", None)
        if hook is None:
            return
        self.state.note("hook", hook.version, hook.entry, "hook_interrupted")
        self.store.commit(self.state)
        self.events.emit("hook_result", {
            "update": hook.entry, "kind": "hook", "version": hook.version,
            "status": "interrupted", "returncode": None, "duration_s": None,
            "stdout": "", "stderr": "the serve process restarted while the hook ran",
        })
