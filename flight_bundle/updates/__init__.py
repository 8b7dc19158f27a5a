"""Signed drop-in updates of a flying bundle: policy, translator, runtime config, script hooks.

One module per job, top to bottom (an import-linter contract keeps the order):

* ``watcher``: the scan loop the serve loop calls between cycles (:func:`watcher.make_hook`);
* ``swap``: commit, swap, health trial, rollback, restore at start-up;
  ``hooks``: a script hook run once in a child process;
* ``validation``: an update's files parsed and dry-run before they are trusted;
  ``events``: the acknowledgements sent down;
* ``intake``: complete, signed, fresh entries found in the exchange directory, hostile ones
  refused;
* ``store``: the persistent state (slots, ``state.json``); ``signature``: Ed25519 verification;
* ``files``: no-follow reads and durable writes; ``dirwatch``: inotify where it works;
  ``folders``: moves into ``archive/`` and ``rejected/`` that never follow a link.
"""
