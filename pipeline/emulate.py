"""The ground engineering model: the twin plays the host bus computer for a running bundle.

``pipeline emulate MISSION --bundle BUNDLE`` starts ``flight-bundle serve`` on a ground-test
copy of the bundle in which every action is ``autonomous`` (the copy has its own manifest, with
a note saying so; the flight bundle itself is never changed). The twin then streams telemetry
records in the mission's column names and units over localhost UDP, and executes the command
each record comes back with: the bundle flies the twin in a closed loop, through the same
translator, policy and serve loop that would fly.

The same seeded episode is also flown in process (the bundle's numpy policy on the twin's own
observation); the two survival times must match.

``--phase 5`` (:func:`pipeline.phase5.phase5`) flies the bundle's own authority instead (a
human approves each ``recommend`` action) in a time-accelerated campaign with a scripted
operator.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pipeline.telemetry_writer import telemetry_record
from pipeline.training.export import make_manifest, write_bundle
from schemas import bundle as layout
from schemas.bundle import AuthoritySettings
from schemas.errors import StageError

if TYPE_CHECKING:
    from schemas.mission import MissionConfig

READY_TIMEOUT_S = 60.0
REPLY_TIMEOUT_S = 5.0


@dataclass(frozen=True)
class Flight:
    """One seeded episode flown by the bundle.

    Attributes:
        steps: Decision steps taken.
        survival_s: [s] Simulated time reached.
        terminated: The episode ended in a failure.
        failure: Which failure check fired, if any.
        actions: The action index of every step.
        no_command: Steps for which no command came back (the previous action was held).
    """

    steps: int
    survival_s: float
    terminated: bool
    failure: str | None
    actions: tuple[int, ...]
    no_command: int = 0


@dataclass(frozen=True)
class Emulation:
    """The closed loop over UDP beside the in-process evaluation of the same episode."""

    closed_loop: Flight
    in_process: Flight
    seed: int
    duration_s: float
    median_round_trip_ms: float

    @property
    def survival_matches(self) -> bool:
        a, b = self.closed_loop, self.in_process
        return (
            a.terminated == b.terminated
            and a.failure == b.failure
            and abs(a.survival_s - b.survival_s) < 1e-6
        )

    @property
    def action_disagreements(self) -> int:
        pairs = zip(self.closed_loop.actions, self.in_process.actions, strict=False)
        return sum(1 for x, y in pairs if x != y)

    def summary(self) -> dict[str, Any]:
        out = {
            "seed": self.seed,
            "duration_s": self.duration_s,
            "survival_matches": self.survival_matches,
            "action_disagreements": self.action_disagreements,
            "median_round_trip_ms": self.median_round_trip_ms,
        }
        for name in ("closed_loop", "in_process"):
            flight = asdict(getattr(self, name))
            flight.pop("actions")
            out[name] = flight
        return out


def autonomous_copy(bundle_path: Path, out_dir: Path) -> Path:
    """A ground-test copy of a verified bundle with every action autonomous (re-manifested)."""
    from flight_bundle.bundle import load_bundle, read_files

    bundle = load_bundle(bundle_path)
    files = {k: v for k, v in read_files(Path(bundle_path)).items() if k != layout.MANIFEST}
    authority = AuthoritySettings(default="autonomous", actions={})
    files[layout.AUTHORITY] = (
        json.dumps(authority.model_dump(mode="json"), indent=2, sort_keys=True) + "\n"
    ).encode()
    m = bundle.manifest
    manifest = make_manifest(
        m.mission,
        files,
        m.validation,
        m.observation_size,
        m.action_names,
        note=f"ground test copy of bundle {m.bundle_version}: every action autonomous",
    )
    target = Path(out_dir) / "bundle-autonomous"
    write_bundle(files, manifest, target, archive=None)
    return target


def fly_in_process(mission: MissionConfig, policy: Any, seed: int, duration_s: float) -> Flight:
    """The episode flown in process: the policy acts on the twin's own observation."""
    from flight_bundle.lstm import carried_state
    from twin import make_env

    env = make_env(mission, seed=seed, duration_s=duration_s)
    obs, _ = env.reset(seed=seed)
    actions: list[int] = []
    carried = carried_state(policy)  # a recurrent policy carries its state, as onboard
    while True:
        action = int(carried.probs(obs).argmax()) if carried is not None else policy.act(obs)
        actions.append(action)
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    env.close()
    return _flight(actions, terminated, info)


def _flight(actions: list[int], terminated: bool, info: dict, no_command: int = 0) -> Flight:
    """Survival is the failure time when a check fired, else the time reached."""
    t = info.get("failure_time_s") if terminated else None
    survival = float(t if t is not None else info["sim_time_s"])
    return Flight(len(actions), survival, bool(terminated), info.get("failure"), tuple(actions),
                  no_command)


class ServeProcess:
    """A ``flight-bundle serve`` subprocess on a localhost UDP port (``extra``: more options)."""

    def __init__(self, bundle: Path, outbox: Path, extra: tuple[str, ...] = ()):
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "flight_bundle.onboard_cli", "serve", str(bundle),
             "--telemetry", "udp:0", "--outbox", str(outbox), "--announce", *extra],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        self.port = self._wait_ready()

    def _wait_ready(self) -> int:
        deadline = time.monotonic() + READY_TIMEOUT_S
        seen: list[str] = []
        stderr = self.proc.stderr
        while stderr is not None and time.monotonic() < deadline:
            line = stderr.readline()
            if not line:
                break
            if line.startswith("ready udp:"):
                return int(line.split(":")[1])
            seen.append(line)
        self.stop()
        said = "".join(seen)[-600:].strip()
        raise StageError(
            f"emulate: flight-bundle serve did not start (exit {self.proc.returncode}): {said}"
        )

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()  # SIGTERM: the serve loop shuts down cleanly
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def fly_closed_loop(mission: MissionConfig, port: int, seed: int, duration_s: float):
    """The twin as host bus computer: telemetry out over UDP, commands back, executed."""
    from twin import make_env

    env = make_env(mission, seed=seed, duration_s=duration_s)
    env.reset(seed=seed)
    actions: list[int] = []
    trips: list[float] = []
    held, no_command = 0, 0
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.settimeout(REPLY_TIMEOUT_S)
        while True:
            record = telemetry_record(env.unwrapped.state, mission)
            start = time.perf_counter()
            sock.sendto(json.dumps(record).encode(), ("127.0.0.1", port))
            try:
                reply = json.loads(sock.recvfrom(65536)[0])
                held = int(reply["detail"]["action_index"])
                trips.append((time.perf_counter() - start) * 1e3)
            except TimeoutError:
                no_command += 1  # no recommendation: the bus keeps its current mode
            actions.append(held)
            _, _, terminated, truncated, info = env.step(held)
            if terminated or truncated:
                break
    env.close()
    trips.sort()
    flight = _flight(actions, terminated, info, no_command)
    return flight, (trips[len(trips) // 2] if trips else float("nan"))


def emulate(
    mission: MissionConfig,
    bundle_path: Path,
    work_dir: Path,
    seed: int,
    duration_s: float,
    port: int | None = None,
):
    """Fly one seeded episode in a closed loop over UDP and in process; compare.

    Args:
        mission: The mission the bundle was built for.
        bundle_path: The flight bundle (directory or archive); it is never modified.
        work_dir: Where the ground-test copy, the outbox and ``emulation.json`` go.
        seed: Episode seed (both flights).
        duration_s: [s] Episode length.
        port: Stream to a ``flight-bundle serve`` already listening on this localhost UDP
            port instead of starting one on an all-autonomous copy (actions it only
            recommends send no command back; the twin then holds its current action).

    Raises:
        BundleError: the bundle fails verification.
        StageError: the serve process does not start.
    """
    from flight_bundle.bundle import load_bundle

    work_dir = Path(work_dir)
    work_dir.mkdir(parents=True, exist_ok=True)
    bundle = load_bundle(bundle_path)
    if bundle.manifest.mission != mission.name:
        raise StageError(
            f"emulate: the bundle is for mission {bundle.manifest.mission!r}, not {mission.name!r}"
        )
    if port is not None:
        closed, rtt = fly_closed_loop(mission, port, seed, duration_s)
    else:
        copy = autonomous_copy(bundle_path, work_dir)
        server = ServeProcess(copy, work_dir / "outbox")
        try:
            closed, rtt = fly_closed_loop(mission, server.port, seed, duration_s)
        finally:
            server.stop()
    in_process = fly_in_process(mission, bundle.policy, seed, duration_s)
    result = Emulation(closed, in_process, seed, duration_s, rtt)
    (work_dir / "emulation.json").write_text(json.dumps(result.summary(), indent=2) + "\n")
    return result

