"""Sweeps: expand mission files and overrides into trials, run them, gather one table.

A sweep comes from three places, combined as a Cartesian product:

* **Comma lists on the command line**, Hydra's sweep syntax: ``train.learning_rate=1e-4,3e-4``
  (also ``range(0,3)`` and any other Hydra sweep). ``train.seeds=[0,1,2]`` is a list value, not a
  sweep; see seeds below.
* **Lists in the mission file where the schema expects one value**: ``learning_rate: [1e-4,
  3e-4]`` or ``capacity: ["10 W*h", "20 W*h"]``. Fields that hold a list anyway (``seeds``,
  ``net_arch``, vectors such as ``"[0.1, 0.1, 0.34] m"``) are never read as a sweep.
* **Several mission files** in one command (``pipeline run missions/*.yaml``).

In a sweep every training seed is its own trial (``train.seeds=[0,1,2]`` gives three), so seeds
run in parallel on a cluster. Each trial is a normal run dir (``<sweep>/trials/<trial id>/``)
running the stages up to and including ``train``, with its own checkpoints and resume. The table
(``sweep.csv`` and ``sweep.json`` in the sweep dir, :mod:`pipeline.sweep.table`) has one row per
trial: its settings, status, survival rate, mean return, validation pass rate (filled for the
trial that was validated), wall time, and where its run dir is. The best trial (survival rate first, then mean
return, the training stage's own order) goes on to validate and bundle in its run dir.

Modules, bottom up: :mod:`.trial` (the records), :mod:`.expand` (files and overrides to
trials), :mod:`.table` (outcomes to rows), :mod:`.executors` (where trials run: the protocol,
the worker function, local and Ray), :mod:`.driver` (:func:`~pipeline.sweep.driver.run_sweep`).
"""
