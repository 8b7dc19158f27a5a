"""The operator console: a local web app over the operations ledger (``pipeline ops serve``).

Modules, one noun each:

* :mod:`~pipeline.ops.console.settings`: what the console serves (mission, ledger, bundle, run
  dir, uplink and key directories) and where it binds.
* :mod:`~pipeline.ops.console.auth`: operator passwords (argon2) and the signed-in operator.
* :mod:`~pipeline.ops.console.csrf`: the per-session token every form carries.
* :mod:`~pipeline.ops.console.views`: the pages' contents, built from the ledger, the bundle
  and the validate report (no HTTP in it).
* :mod:`~pipeline.ops.console.operations`: approve, reject, promote, demote: the same library
  functions the CLI calls, each recorded with who did it.
* :mod:`~pipeline.ops.console.app`: the FastAPI app (routes, templates, sessions);
  :func:`~pipeline.ops.console.app.serve` runs it with uvicorn.
"""
