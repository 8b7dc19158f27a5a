"""What the console serves and where it binds.

The console reads the ledger, the flying bundle (its manifest, specs and numpy policy), the
validate stage's output (the report and its PNGs) and the mission (its ``trust:`` section), and
writes signed drop-ins into the uplink directory. It binds to 127.0.0.1 unless told otherwise:
the console is a local tool; serving it to a network is an explicit choice (``--host``).
"""

from __future__ import annotations

import os
import secrets
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from schemas.mission import MissionConfig

#: Where the console listens unless told otherwise.
DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8470
#: The session-signing secret inside the ops directory (made 0600 on first start).
SECRET_FILE = "console.secret"


@dataclass(frozen=True)
class ConsoleSettings:
    """Everything the console app needs.

    Attributes:
        mission: The resolved mission (actions, observation spec, ``trust:``).
        ledger_url: The ledger's database URL.
        bundle: The flying bundle (directory or archive).
        uplink_dir: Where approval files and authority updates are written.
        operator_keys: Directory of operators' approval signing keys (``NAME.secret``).
        update_key: The mission's update key (signs promote/demote authority updates), or None
            (the per-action page then says promotion needs one).
        validate_dir: The validate stage's output (``report.json`` and its PNGs), or None.
        session_secret: Signs the session cookie.
        approval_expiry_s: [s] How long after a decision (mission time) an approval is valid.
        host: Bind address.
        port: TCP port.
    """

    mission: MissionConfig
    ledger_url: str
    bundle: Path
    uplink_dir: Path
    operator_keys: Path
    session_secret: str
    update_key: Path | None = None
    validate_dir: Path | None = None
    approval_expiry_s: float = 3600.0
    host: str = DEFAULT_HOST
    port: int = DEFAULT_PORT


def session_secret(ops_dir: Path) -> str:
    """The ops directory's session secret, made on first use (owner-only file)."""
    path = Path(ops_dir) / SECRET_FILE
    if path.exists():
        return path.read_text(encoding="utf-8").strip()
    path.parent.mkdir(parents=True, exist_ok=True)
    value = secrets.token_urlsafe(48)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as fh:
        fh.write(value + "\n")
    return value
