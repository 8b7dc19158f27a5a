"""The operations ledger's schema (SQLAlchemy Core) and its versioned migrations.

One database per mission: SQLite by default (``<ops dir>/ledger.sqlite``), or any server
SQLAlchemy reaches by URL (``postgresql+psycopg://user@host/db``; the ``CUBESAT_LEDGER_URL``
environment variable or ``--db``). Only portable Core constructs are used (no dialect types);
the one dialect-specific statement, insert-or-ignore, is built per dialect in
:func:`insert_ignore`.

Times: ``*_s`` columns are mission time [s] (the decision records' ``time_s``, counted from the
mission epoch), the clock every trust window is measured in; ``*_utc`` columns are the ground's
wall clock (ISO 8601, UTC) for the audit trail.

Tables (version :data:`SCHEMA_VERSION`):

- ``decisions``: one row per decision cycle the downlink brought down, unique on
  ``(layout_id, time_s, cycle)`` (the bundle's downlink layout, mission time, and the cycle
  counter that restarts with the serve process).
- ``approvals`` / ``rejections``: an operator's verdict on one decision (at most one of either);
  a rejection carries the reason. An approval's ``command_id`` links the onboard command event
  it produced once that is ingested. The decision's ``verdict`` column repeats the verdict
  (and ``overridden``) for fast queries; the three tables are the record.
- ``overrides``: the spacecraft did something other than the decision's action (a mode signal
  in telemetry or a command event naming another action).
- ``commands``: every command event (autonomous or approved), unique like decisions; their
  ``outcomes``: battery and wheel margins over the next N decisions.
- ``gaps``: sequence gaps in the downlink, recorded as gaps (never filled in).
- ``promotions``: every promotion and demotion with its evidence and its hash.
- ``operators``: who may sign in to the console (password hash only).
- ``ingests``: one row per ingest run (what it read, what it added).
- ``schema_version``: the migrations applied.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path

import sqlalchemy as sa
from sqlalchemy.engine import Connection, Engine

from schemas.errors import PipelineError

#: Environment variable naming the ledger's database URL (beats the default SQLite file).
URL_ENV = "CUBESAT_LEDGER_URL"
#: The SQLite file inside a mission's ops directory.
SQLITE_NAME = "ledger.sqlite"

metadata = sa.MetaData()

decisions = sa.Table(
    "decisions", metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("layout_id", sa.BigInteger, nullable=False),
    sa.Column("time_s", sa.Float, nullable=False),
    sa.Column("cycle", sa.Integer, nullable=False),
    sa.Column("bundle", sa.String(64)),  # the runtime's version label, when an event said it
    sa.Column("action", sa.String(64)),  # None: no recommendation (refused telemetry)
    sa.Column("authority", sa.String(16)),
    sa.Column("approval", sa.String(16), nullable=False),
    sa.Column("probs", sa.Text, nullable=False),  # JSON object action -> probability
    sa.Column("observation", sa.Text, nullable=False),  # JSON object component -> value
    sa.Column("telemetry", sa.Text, nullable=False),  # JSON object "column [unit]" -> value
    sa.Column("problems", sa.Text, nullable=False),  # JSON list of texts
    sa.Column("battery_fraction", sa.Float),  # [1] observed battery charge fraction
    sa.Column("wheel_fraction", sa.Float),  # [1] largest |wheel speed| / max speed
    sa.Column("ingest_id", sa.Integer, sa.ForeignKey("ingests.id")),
    # the verdict the approvals / rejections / overrides rows hold, kept beside the decision
    # so that pending and evidence queries need no subquery: approved, rejected, overridden
    sa.Column("verdict", sa.String(16)),
    sa.UniqueConstraint("layout_id", "time_s", "cycle", name="uq_decisions_key"),
)
sa.Index("ix_decisions_action_time", decisions.c.action, decisions.c.time_s)  # the latest ones
# covers the evidence queries (per action, reviewed, in a window) without reading the rows
sa.Index("ix_decisions_evidence", decisions.c.action, decisions.c.authority, decisions.c.verdict,
         decisions.c.time_s)
sa.Index("ix_decisions_time", decisions.c.time_s)
sa.Index("ix_decisions_pending", decisions.c.authority, decisions.c.verdict, decisions.c.time_s)

approvals = sa.Table(
    "approvals", metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("decision_id", sa.Integer, sa.ForeignKey("decisions.id"), nullable=False,
              unique=True),
    sa.Column("operator", sa.String(64), nullable=False),
    sa.Column("reviewed_utc", sa.String(32), nullable=False),
    sa.Column("approval_file", sa.Text),  # the signed drop-in written for it, if any
    sa.Column("command_id", sa.Integer, sa.ForeignKey("commands.id")),  # matched on ingest
)

rejections = sa.Table(
    "rejections", metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("decision_id", sa.Integer, sa.ForeignKey("decisions.id"), nullable=False,
              unique=True),
    sa.Column("operator", sa.String(64), nullable=False),
    sa.Column("reason", sa.Text, nullable=False),
    sa.Column("reviewed_utc", sa.String(32), nullable=False),
)

overrides = sa.Table(
    "overrides", metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("decision_id", sa.Integer, sa.ForeignKey("decisions.id"), nullable=False,
              unique=True),
    sa.Column("commanded", sa.String(64), nullable=False),  # what the spacecraft did instead
    sa.Column("source", sa.String(16), nullable=False),  # "telemetry" or "event"
)

commands = sa.Table(
    "commands", metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("layout_id", sa.BigInteger, nullable=False),
    sa.Column("time_s", sa.Float, nullable=False),
    sa.Column("cycle", sa.Integer, nullable=False),
    sa.Column("action", sa.String(64), nullable=False),
    sa.Column("approved_by", sa.String(64)),  # None: the runtime commanded it autonomously
    sa.Column("decision_id", sa.Integer, sa.ForeignKey("decisions.id")),
    sa.UniqueConstraint("layout_id", "time_s", "cycle", name="uq_commands_key"),
)

outcomes = sa.Table(
    "outcomes", metadata,
    sa.Column("command_id", sa.Integer, sa.ForeignKey("commands.id"), primary_key=True),
    sa.Column("decisions", sa.Integer, nullable=False),  # how many of the next N were seen
    sa.Column("min_battery_fraction", sa.Float),
    sa.Column("max_wheel_fraction", sa.Float),
    sa.Column("complete", sa.Boolean, nullable=False),  # all N seen: never recomputed again
)

gaps = sa.Table(
    "gaps", metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("apid", sa.Integer, nullable=False),
    sa.Column("stream", sa.String(32), nullable=False),
    sa.Column("after_seq", sa.Integer, nullable=False),
    sa.Column("before_seq", sa.Integer, nullable=False),
    sa.Column("missing", sa.Integer, nullable=False),  # packets
    sa.Column("after_time_s", sa.Float, nullable=False),
    sa.Column("before_time_s", sa.Float, nullable=False),
    sa.Column("ingest_id", sa.Integer, sa.ForeignKey("ingests.id")),
    sa.UniqueConstraint("apid", "after_seq", "before_seq", "after_time_s", name="uq_gaps_key"),
)

promotions = sa.Table(
    "promotions", metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("action", sa.String(64), nullable=False),
    sa.Column("phase", sa.String(16), nullable=False),  # the phase it went to
    sa.Column("operator", sa.String(64), nullable=False),
    sa.Column("decided_utc", sa.String(32), nullable=False),
    sa.Column("mission_time_s", sa.Float, nullable=False),  # the ledger's latest decision then
    sa.Column("evidence_hash", sa.String(64), nullable=False),
    sa.Column("evidence", sa.Text, nullable=False),  # JSON: the criteria and the row ids
    sa.Column("reason", sa.Text, nullable=False),
    sa.Column("update_dir", sa.Text),  # the signed authority update written
    sa.Column("update_version", sa.BigInteger),
    sa.Column("ack", sa.String(32)),  # the onboard acknowledgement of the update, once ingested
)

operators = sa.Table(
    "operators", metadata,
    sa.Column("name", sa.String(64), primary_key=True),
    sa.Column("password_hash", sa.Text, nullable=False),
    sa.Column("created_utc", sa.String(32), nullable=False),
)

ingests = sa.Table(
    "ingests", metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("source", sa.Text, nullable=False),
    sa.Column("ingested_utc", sa.String(32), nullable=False),
    sa.Column("decisions_new", sa.Integer, nullable=False),
    sa.Column("commands_new", sa.Integer, nullable=False),
    sa.Column("gaps_new", sa.Integer, nullable=False),
)

schema_version = sa.Table(
    "schema_version", metadata,
    sa.Column("version", sa.Integer, primary_key=True, autoincrement=False),
    sa.Column("description", sa.Text, nullable=False),
    sa.Column("applied_utc", sa.String(32), nullable=False),
)

#: The tables migration 1 creates (in dependency order).
_V1 = (ingests, decisions, commands, approvals, rejections, overrides, outcomes, gaps,
       promotions, operators)


def _v1(conn: Connection) -> None:
    for table in _V1:
        table.create(conn)  # with its indexes


#: Migrations in order: (version, what it does, the function applying it). A new schema
#: version appends one (``ALTER TABLE ...`` through Core or ``sa.text``), never edits one.
MIGRATIONS: tuple[tuple[int, str, Callable[[Connection], None]], ...] = (
    (1, "decisions, reviews, overrides, commands, outcomes, gaps, promotions, operators", _v1),
)
SCHEMA_VERSION = MIGRATIONS[-1][0]


class LedgerError(PipelineError):
    """The ledger cannot be opened, or an operation on it is refused."""


def utc_now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def url_for(ops_dir: Path | None = None, url: str | None = None) -> str:
    """The database URL: ``url``, else ``$CUBESAT_LEDGER_URL``, else SQLite in ``ops_dir``."""
    if url:
        return url
    if os.environ.get(URL_ENV):
        return os.environ[URL_ENV]
    if ops_dir is None:
        raise LedgerError(f"ledger: no database: pass --ops DIR or --db URL, or set ${URL_ENV}")
    return f"sqlite:///{Path(ops_dir).resolve() / SQLITE_NAME}"


def connect(url: str) -> Engine:
    """An engine on ``url`` with the schema migrated to :data:`SCHEMA_VERSION`.

    Raises:
        LedgerError: the database cannot be reached, or is newer than this software.
    """
    kwargs = {}
    if url.startswith("sqlite"):
        path = url.partition(":///")[2]
        if path and path != ":memory:":
            Path(path).parent.mkdir(parents=True, exist_ok=True)
        kwargs["connect_args"] = {"timeout": 30}
    try:
        engine = sa.create_engine(url, **kwargs)
        if url.startswith("sqlite"):
            sa.event.listen(engine, "connect", _sqlite_pragmas)
        migrate(engine)
    except sa.exc.SQLAlchemyError as exc:
        raise LedgerError(f"ledger {_safe(url)}: cannot open: {exc.__class__.__name__}: "
                          f"{str(exc).splitlines()[0]}") from exc
    return engine


def _sqlite_pragmas(dbapi_conn, _record) -> None:
    cur = dbapi_conn.cursor()
    cur.execute("PRAGMA foreign_keys=ON")
    cur.execute("PRAGMA journal_mode=WAL")  # the console reads while an ingest writes
    cur.close()


def _safe(url: str) -> str:
    """The URL without its password (for messages)."""
    return sa.engine.make_url(url).render_as_string(hide_password=True)


def current_version(conn: Connection) -> int:
    if not sa.inspect(conn).has_table("schema_version"):
        return 0
    return int(conn.execute(sa.select(sa.func.max(schema_version.c.version))).scalar() or 0)


def migrate(engine: Engine) -> int:
    """Apply the migrations the database lacks, each in its own transaction; returns the
    version reached.

    Raises:
        LedgerError: the database holds a newer schema than this software knows.
    """
    with engine.begin() as conn:
        if not sa.inspect(conn).has_table("schema_version"):
            schema_version.create(conn)
        have = current_version(conn)
    if have > SCHEMA_VERSION:
        raise LedgerError(f"ledger {_safe(str(engine.url))}: schema version {have} is newer than "
                          f"this software's {SCHEMA_VERSION}; upgrade the ground software")
    for version, description, apply in MIGRATIONS:
        if version <= have:
            continue
        with engine.begin() as conn:
            apply(conn)
            conn.execute(schema_version.insert().values(
                version=version, description=description, applied_utc=utc_now()))
    return SCHEMA_VERSION


def insert_ignore(conn: Connection, table: sa.Table, rows: list[dict],
                  keys: tuple[str, ...]) -> int:
    """Insert ``rows``, skipping those whose ``keys`` already exist; returns rows inserted."""
    if not rows:
        return 0
    name = conn.dialect.name
    if name == "sqlite":
        from sqlalchemy.dialects.sqlite import insert
    elif name == "postgresql":
        from sqlalchemy.dialects.postgresql import insert
    else:  # portable fallback: look up the keys first
        have = {tuple(r) for r in conn.execute(sa.select(*(table.c[k] for k in keys)))}
        fresh = [r for r in rows if tuple(r[k] for k in keys) not in have]
        if fresh:
            conn.execute(table.insert(), fresh)
        return len(fresh)
    before = conn.execute(sa.select(sa.func.count()).select_from(table)).scalar_one()
    conn.execute(insert(table).on_conflict_do_nothing(index_elements=list(keys)), rows)
    return conn.execute(sa.select(sa.func.count()).select_from(table)).scalar_one() - before
