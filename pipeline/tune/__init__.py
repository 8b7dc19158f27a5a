"""``pipeline tune``: search training settings and reward weights until the validate gate passes.

A study (Optuna: TPE sampler, median pruner) over the mission's ``tune.space`` (or the default
space of :func:`default_space`). Every trial is a normal run dir (``<out>/trials/<config hash>/``)
running twin -> train -> validate through :func:`pipeline.runner.run_pipeline`: resumable, and a
trial whose settings were tried before finds its stages cached. While a trial trains, each new
checkpoint's held-out evaluation (the train stage's own, :mod:`pipeline.training.checkpoints`)
is reported to Optuna as an intermediate value, and the median pruner stops trials that trail.

Trials rank by the validate gate (passed, then fewest failed checks), then agent survival minus
the rule-based policy's (validate's six-month episodes), then the held-out mean return. The
best is written as a mission override file (:func:`write_override_file`): flat dotted keys, only
those that differ from the mission file, which ``pipeline check MISSION --override FILE`` and
``pipeline run MISSION --override FILE`` apply as Hydra overrides (:func:`override_args`). The
study lives in ``<out>/study.db`` (Optuna's RDB storage on SQLite), so the same command resumes
it; a trial that was running when the study was killed is queued again and resumes its run dir.
Modules, bottom up: :mod:`.space` (the searched settings and how a trial draws them),
:mod:`.overrides` (override files: written from the best trial, read as Hydra overrides),
:mod:`.trial` (running and measuring one trial, its pruning), :mod:`.study` (the Optuna study,
the local and Ray loops, the ranking's output).
"""
