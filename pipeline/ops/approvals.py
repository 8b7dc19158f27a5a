"""Signed approval files: an operator's approvals of pending recommendations, for the uplink.

The console (and ``pipeline update make approval``) calls :func:`make_approvals` with the
approvals an operator gave during a pass; it writes one signed ``approval`` update directory
that is copied into the flight bundle's exchange directory. Onboard, the runtime commands each
approved action if the approval matches a decision it made (``flight_bundle/approvals.py``).

Each approval is signed with the approving operator's own key
(``pipeline keygen --operator NAME``), never with the mission's update key: see
docs/bundle-and-updates.md, "Key custody".
"""

from __future__ import annotations

import secrets
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

from schemas.errors import UpdateError
from schemas.update import Approval, ApprovalFile, ApprovalSettings

#: The file of an ``approval`` update.
APPROVALS_FILE = "approvals.json"


def new_approval_id() -> str:
    """A fresh random approval id (128 bits, 32 hex digits)."""
    return secrets.token_hex(16)


def approval_for(decision: Mapping[str, object], operator: str, expires_in_s: float,
                 note: str = "") -> Approval:
    """The approval of one decision as the downlink brought it down.

    Args:
        decision: A decision row with ``cycle``, ``time_s`` (or ``time [s]``) and ``action``.
        operator: Who approves (the key that signs must be theirs).
        expires_in_s: [s] How long after the decision's time (mission time) it stays valid.
        note: One line from the operator.

    Raises:
        UpdateError: the row lacks a key or has no action (a refused record).
    """
    try:
        time_s = decision["time_s"] if "time_s" in decision else decision["time [s]"]
        cycle, action = decision["cycle"], decision["action"]
    except KeyError as exc:
        raise UpdateError(f"approval: the decision row has no {exc.args[0]!r} (keys: "
                          f"{sorted(decision)[:12]})") from exc
    if action is None:
        raise UpdateError(f"approval: decision of cycle {cycle} has no action (the record was "
                          "refused onboard): nothing to approve")
    t = float(time_s)  # type: ignore[arg-type]
    return Approval(id=new_approval_id(), cycle=int(cycle), time_s=t,  # type: ignore[arg-type]
                    action=str(action), operator=operator, expires_s=t + float(expires_in_s),
                    note=note)


def make_approvals(
    bundle: Path,
    approvals: Sequence[Approval],
    key: Path,
    out_dir: Path,
    *,
    version: int | None = None,
    description: str = "",
    operators: ApprovalSettings | None = None,
) -> Path:
    """Write one signed ``approval`` update holding ``approvals``; returns ``out_dir``.

    Args:
        bundle: The flying bundle (directory or archive): the file names it by its manifest
            hash, and its ``updates.json`` lists the operators' keys.
        approvals: A pass's worth of approvals, all by the operator whose key signs.
        key: That operator's secret key (``keys/operators/NAME.secret``).
        out_dir: The update directory to write (must not exist or be empty); copy it into the
            exchange directory as it is.
        version: The manifest's version; for approvals only a label (default: the UNIX time
            in microseconds), never a replay guard: the ids are.
        description: One line.
        operators: The approval settings in force onboard when a config update changed the
            bundle's (an operator added later); default the bundle's.

    Raises:
        UpdateError: no approvals, more than the bundle's ``max_per_file``, an approval by
            another operator than the key's, a key no operator holds, ids twice.
    """
    from pipeline.signing import sign_update

    if not approvals:
        raise UpdateError("approvals: none given; an approval file carries at least one")
    try:
        body = ApprovalFile(approvals=tuple(approvals))
    except ValueError as exc:
        raise UpdateError(f"approvals: {str(exc)[:400]}") from exc
    data = body.model_dump_json(indent=1).encode() + b"\n"
    sign_update(
        "approval", {APPROVALS_FILE: data}, bundle=Path(bundle), key=Path(key),
        out_dir=Path(out_dir), version=time.time_ns() // 1000 if version is None else version,
        description=description or f"{len(approvals)} approval(s) by {approvals[0].operator}",
        operators=operators,
    )
    return Path(out_dir)
