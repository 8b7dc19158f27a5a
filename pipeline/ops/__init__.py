"""Ground operations: the ledger of what the satellite decided and what operators did.

:mod:`pipeline.ops.db` holds the schema (SQLAlchemy Core, SQLite or PostgreSQL) and its
migrations, :mod:`pipeline.ops.ledger` the read and write API the CLI and the console call,
:mod:`pipeline.ops.ingest` feeds it from the downlink, :mod:`pipeline.ops.criteria` weighs the
evidence against a mission's ``trust:`` section, :mod:`pipeline.ops.promote` writes the signed
authority updates, :mod:`pipeline.ops.approvals` the signed approval files.
"""
