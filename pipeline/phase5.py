"""Phase 5 on the ground: a time-accelerated campaign in which a scripted operator approves.

``pipeline emulate MISSION --bundle B --phase 5`` runs :func:`phase5`: the bundle flies its own
authority in ``flight-bundle serve``, the twin plays the bus computer (as in
:mod:`pipeline.emulate`), a scripted operator (:class:`pipeline.ops.scripted.ScriptedOperator`)
approves through signed drop-ins and reviews each pass in the ledger, and after the campaign an
action that meets the mission's ``trust:`` criteria is promoted and demoted again.
"""

from __future__ import annotations

import json
import os
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pipeline.emulate import REPLY_TIMEOUT_S, ServeProcess
from pipeline.telemetry_writer import telemetry_record
from pipeline.training.export import make_manifest, write_bundle
from schemas import bundle as layout
from schemas.errors import PipelineError, StageError

if TYPE_CHECKING:
    from schemas.mission import MissionConfig

#: [s] How long phase 5 waits for the runtime to command an approval it was sent.
APPROVAL_TIMEOUT_S = 3.0




def phase5_copy(bundle_path: Path, out_dir: Path, pass_interval_s: float) -> Path:
    """A ground-test copy of a bundle for a time-accelerated campaign: its downlink flushes
    every ``pass_interval_s`` of record time (one emulated pass) and its update watcher scans
    the exchange directory between every two cycles (the wall clock of an accelerated loop is
    no measure of mission time); authority, keys and operators stay the bundle's."""
    from flight_bundle.bundle import load_bundle, read_files
    from schemas.update import UPDATES_FILE

    bundle = load_bundle(bundle_path)
    files = {k: v for k, v in read_files(Path(bundle_path)).items() if k != layout.MANIFEST}
    downlink = json.loads(files[layout.DOWNLINK])
    downlink.setdefault("settings", {})["pass_interval_s"] = float(pass_interval_s)
    files[layout.DOWNLINK] = (json.dumps(downlink, indent=2, sort_keys=True) + "\n").encode()
    if UPDATES_FILE in files:
        updates = json.loads(files[UPDATES_FILE])
        updates.setdefault("limits", {})["poll_interval_s"] = 0.0
        files[UPDATES_FILE] = (json.dumps(updates, indent=2, sort_keys=True) + "\n").encode()
    m = bundle.manifest
    manifest = make_manifest(
        m.mission, files, m.validation, m.observation_size, m.action_names,
        note=f"ground test copy of bundle {m.bundle_version}: a pass every "
             f"{pass_interval_s:g} s of record time, updates scanned every cycle",
    )
    target = Path(out_dir) / "bundle-phase5"
    write_bundle(files, manifest, target, archive=None)
    return target


@dataclass
class _Live:
    """What the serve loop printed for one cycle (``--operator``): its verdict line."""

    cycle: int
    time_s: float
    verb: str  # "COMMANDED", "RECOMMEND" or "NONE"
    action: str | None
    probs: dict[str, float]


def _read_live(stdout) -> _Live:
    """The next cycle's header line on the serve loop's stdout (instruction lines skipped)."""
    while True:
        line = stdout.readline()
        if not line:
            raise StageError("emulate --phase 5: flight-bundle serve stopped (stdout closed)")
        if not line.startswith("cycle ") or ": COMMANDED (approved by " in line:
            continue  # instruction lines; an approved command's line (the reply carries it)
        head, _, rest = line.partition(": ")
        parts = head.split()
        cycle, time_s = int(parts[1]), float(parts[2].removeprefix("t="))
        if rest.startswith("NO RECOMMENDATION"):
            return _Live(cycle, time_s, "NONE", None, {})
        verb = "COMMANDED" if rest.startswith("COMMANDED") else "RECOMMEND"
        words = rest.split(") ", 1)[1]
        action, _, probs_text = words.partition("  [")
        probs = {}
        for item in probs_text.rstrip("]\n").split(", "):
            name, _, p = item.rpartition(" ")
            if name:
                probs[name] = float(p)
        return _Live(cycle, time_s, verb, action.strip(), probs)


def _drain(stream) -> None:
    """Read a pipe to its end in a thread (a full stderr pipe would stall the serve loop)."""
    import threading

    threading.Thread(target=lambda: [None for _ in stream], daemon=True).start()


def phase5(
    mission: MissionConfig,
    bundle_path: Path,
    work_dir: Path,
    *,
    ops_dir: Path,
    key: Path,
    operator: Any,
    seed: int = 0,
    days: float = 30.0,
    pass_every: int = 72,
    promote: bool = True,
    after_days: float = 1.0,
    db_url: str | None = None,
    log: Any = None,
) -> dict[str, Any]:
    """A time-accelerated phase-5 campaign, then (``promote``) a promotion and a demotion.

    The bundle flies its own authority in ``flight-bundle serve --exchange --operator`` (a
    ground-test copy, :func:`phase5_copy`); the twin plays the bus computer, streaming
    telemetry as fast as the loop answers and executing every command the runtime sends
    back; with none it holds its mode. The scripted operator
    (:class:`pipeline.ops.scripted.ScriptedOperator`)

    1. watches the live recommendations (the serve loop's ``--operator`` lines) and answers
       each new standing recommendation (an action other than the one the bus flies) at once:
       an approval is a signed ``approval`` drop-in (signed with
       ``<key>/operators/<name>.secret``) moved into the exchange directory, and the emulator
       waits for the runtime to command it back; a rejection makes the operator command its
       own choice to the bus directly. (lime's margins allow no wait for a pass: drifting
       through an eclipse empties its battery within the hour.)
    2. every ``pass_every`` decisions (a pass; the copy's downlink flushes then) ingests the
       pass's downlink into the ledger (:mod:`pipeline.ops.ingest`) and reviews every
       recommendation brought down (:meth:`ScriptedOperator.review_pass`), with the same
       verdicts as it gave live.

    After ``days`` (mission time): ``ops status``; the eligible action with the most reviews
    is promoted (its signed authority update moved into the exchange directory), flown
    ``after_days``, then demoted and flown ``after_days`` more. The ledger holds the whole
    episode; the summary (also ``<work>/phase5.json``) says which actions met their criteria,
    how the running bundle acknowledged each update, and what it commanded on its own before,
    during and after the promotion.

    Raises:
        StageError: the serve process does not start or stops.
        LedgerError / UpdateError: the ledger or the signing fails.
    """
    from flight_bundle.bundle import load_bundle
    from pipeline.ops.ingest import bundle_layouts
    from pipeline.ops.ledger import Ledger
    from pipeline.ops.promote import status
    from pipeline.ops.scripted import send_approval
    from twin import make_env

    say = log or (lambda _m: None)
    work_dir = Path(work_dir)
    work_dir.mkdir(parents=True, exist_ok=True)
    bundle = load_bundle(bundle_path)
    if bundle.manifest.mission != mission.name:
        raise StageError(f"emulate: the bundle is for mission {bundle.manifest.mission!r}, "
                         f"not {mission.name!r}")
    if pass_every < 1:
        raise StageError(f"emulate --phase 5: --pass-every: expected at least 1, got {pass_every}")
    interval = mission.episode.decision_interval
    copy = phase5_copy(bundle_path, work_dir, pass_every * interval)
    outbox, exchange, uplink = work_dir / "outbox", work_dir / "exchange", Path(ops_dir) / "uplink"
    for d in (exchange, uplink):
        d.mkdir(parents=True, exist_ok=True)
    ledger = Ledger.open(ops_dir, db_url)
    layouts = bundle_layouts(copy)
    scales = {c.name: c.scale for c in mission.observation_spec.components}
    op_key = Path(key) / "operators" / f"{operator.name}.secret"
    if not op_key.exists() or operator.name not in _bundle_operators(copy):
        raise StageError(f"emulate --phase 5: operator {operator.name!r} has no approval key the "
                         f"bundle lists ({op_key}; hint: `pipeline keygen --operator "
                         f"{operator.name}` before the bundle stage)")
    names = list(bundle.action_spec.names)
    loop = _Phase5Loop(ledger, operator, layouts, scales, mission.trust.outcome_decisions,
                       outbox, names)
    server = ServeProcess(copy, outbox, ("--exchange", str(exchange), "--operator"))
    _drain(server.proc.stderr)
    total_days = days + (2 * after_days if promote else 0.0)
    env = make_env(mission, seed=seed, duration_s=total_days * 86400.0)
    env.reset(seed=seed)
    plan = [("campaign", days)] + ([("promoted", after_days), ("demoted", after_days)]
                                  if promote else [])
    result: dict[str, Any] = {"seed": seed, "days": days, "pass_every": pass_every,
                              "operator": operator.name, "disagree": dict(operator.disagree),
                              "bundle": str(copy)}
    start = time.perf_counter()
    held, steps, failure, ended, end_s = 0, 0, None, False, 0.0
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.settimeout(REPLY_TIMEOUT_S)
            for stage, span_days in plan:
                end_s += span_days * 86400.0
                if stage != "campaign":
                    change = loop.change_phase(stage, result, mission, copy, key, uplink, exchange)
                    if change is None:
                        say("phase 5: no action meets its criteria; nothing promoted")
                        break
                    result[stage]["at_s"] = float(env.unwrapped.state.sim_time_s)
                    say(f"phase 5: {stage} {change.action} (update v{change.update_version})")
                counts = loop.commanded.setdefault(stage, {})
                while float(env.unwrapped.state.sim_time_s) < end_s - 1e-6:
                    time_s = float(env.unwrapped.state.sim_time_s)
                    record = telemetry_record(env.unwrapped.state, mission)
                    sock.sendto(json.dumps(record).encode(), ("127.0.0.1", server.port))
                    live = _read_live(server.proc.stdout)
                    if live.verb == "COMMANDED":
                        held = _take_command(sock, held, counts, live.action)
                    elif live.verb == "RECOMMEND" and live.action != names[held]:
                        # a new standing recommendation: the operator answers it at once
                        v = operator.verdict(live.cycle, live.action, live.probs)
                        if v.approve:
                            try:
                                f = send_approval(copy, {"cycle": live.cycle, "time_s": time_s,
                                                         "action": live.action}, operator.name,
                                                  op_key, uplink, exchange, pass_every * interval)
                                loop.files[live.cycle] = str(f)
                                held = _take_command(sock, held, loop.approved, live.action,
                                                     APPROVAL_TIMEOUT_S)
                            except PipelineError as exc:
                                loop.totals["approval_errors"] += 1
                                say(f"phase 5: approval of cycle {live.cycle} not sent: {exc}")
                        else:
                            held = names.index(v.command)  # the operator commands its own choice
                    steps += 1
                    if steps % pass_every == 0:
                        loop.pass_done()
                    _, _, terminated, truncated, info = env.step(held)
                    if terminated or truncated:
                        failure = info.get("failure") if terminated else None
                        ended = True
                        break
                if ended:
                    break
    finally:
        server.stop()
    wall = time.perf_counter() - start
    loop.pass_done()  # the last window, flushed at shutdown
    final = status(ledger, mission.trust, copy)
    result.update({
        "steps": steps, "failure": failure,
        "mission_days": float(env.unwrapped.state.sim_time_s) / 86400.0, "wall_s": wall,
        "reviews": loop.totals, "approved_commands": loop.approved,
        "commanded_autonomously": loop.commanded, "ingest": loop.ingest_figures(),
        "status": _status_json(final),
        "acks": {p["id"]: {"action": p["action"], "phase": p["phase"], "ack": p["ack"]}
                 for p in ledger.promotions()},
        "ledger": ledger.counts(),
    })
    env.close()
    ledger.close()
    (work_dir / "phase5.json").write_text(json.dumps(result, indent=2, default=str) + "\n")
    return result


def _take_command(sock: socket.socket, held: int, counts: dict[str, int], action: str,
                  timeout_s: float = REPLY_TIMEOUT_S) -> int:
    """The command the runtime sends back (autonomous, or approved), else the held mode."""
    sock.settimeout(timeout_s)
    try:
        reply = json.loads(sock.recvfrom(65536)[0])
    except TimeoutError:
        return held
    detail = reply.get("detail", {})
    counts[detail.get("action", action)] = counts.get(detail.get("action", action), 0) + 1
    return int(detail["action_index"])


class _Phase5Loop:
    """The ground side of the campaign: ingest per pass, the operator's reviews, the figures."""

    def __init__(self, ledger, operator, layouts, scales, outcome_decisions, outbox, names):
        self.ledger, self.operator, self.layouts, self.scales = ledger, operator, layouts, scales
        self.n_out, self.outbox, self.names = outcome_decisions, outbox, names
        self.seen: set[str] = set()
        self.files: dict[int, str] = {}
        self.totals = {"approved": 0, "rejected": 0, "approval_errors": 0}
        self.approved: dict[str, int] = {}
        self.commanded: dict[str, dict[str, int]] = {}
        self._ingested, self._ingest_s = 0, 0.0

    def pass_done(self) -> None:
        new = sorted(p for p in self.outbox.glob("*.pkt") if p.name not in self.seen)
        if new:
            t0 = time.perf_counter()
            rep = self.ledger.ingest(new, self.n_out, self.scales, self.layouts)
            self._ingest_s += time.perf_counter() - t0
            self._ingested += rep.decisions_new
            self.seen.update(p.name for p in new)
        got = self.operator.review_pass(self.ledger, self.files)
        self.totals["approved"] += got["approved"]
        self.totals["rejected"] += got["rejected"]

    def ingest_figures(self) -> dict[str, Any]:
        rate = self._ingested / self._ingest_s if self._ingest_s else None
        return {"decisions": self._ingested, "seconds": self._ingest_s, "decisions_per_s": rate}

    def change_phase(self, stage, result, mission, bundle, key, uplink, exchange):
        from pipeline.ops.promote import demote, promote, status

        if stage == "promoted":
            rows = status(self.ledger, mission.trust, bundle)
            result["before_promotion"] = _status_json(rows)
            ready = [s for s in rows if s.eligible]
            if not ready:
                result["promoted"] = None
                return None
            pick = max(ready, key=lambda s: s.counts["reviewed"]).action
            change = promote(self.ledger, mission.trust, pick, bundle=bundle, key=key,
                             uplink=uplink, operator=self.operator.name)
        else:
            pick = result["promoted"]["action"]
            change = demote(self.ledger, mission.trust, pick, bundle=bundle, key=key,
                            uplink=uplink, operator=self.operator.name,
                            reason="end of the emulated trial")
        os.rename(change.update_dir, Path(exchange) / change.update_dir.name)
        result[stage] = {"action": pick, "promotion": change.promotion_id,
                         "evidence_hash": change.evidence_hash, "version": change.update_version}
        return change


def _bundle_operators(bundle: Path) -> set[str]:
    """The operators whose approval keys the bundle lists (``updates.json``)."""
    path = Path(bundle) / "updates.json"
    try:
        return set(json.loads(path.read_text()).get("approvals", {}).get("operators", {}))
    except (OSError, ValueError):
        return set()


def _status_json(rows) -> list[dict[str, Any]]:
    return [{"action": s.action, "phase": s.phase, "eligible": s.eligible,
             "missing": s.missing, "counts": s.counts, "demote_flags": list(s.demote_flags)}
            for s in rows]
