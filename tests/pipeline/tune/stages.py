"""Stand-in train and validate stages for ``pipeline tune``'s tests (the twin stage's stand-in
is :class:`tests.pipeline.tiny.NoTwin`): a study in a fraction of a second per trial, scored by
how close ``train.learning_rate`` is to 1e-3."""

from __future__ import annotations

import json
import math
import os
import time

from pipeline.rundir import write_json_atomic

#: [s] Sleep per stand-in checkpoint (the Ray test leaves the driver time to read them).
STEP_ENV = "FAKE_TUNE_STEP_S"
#: The rule-based policy's survival every stand-in reports.
RULE_SURVIVAL = 0.5


def score(learning_rate: float, width: float) -> float:
    """1 at a learning rate of 1e-3, falling linearly to 0 ``width`` decades away."""
    return max(0.0, 1 - abs(math.log10(learning_rate) + 3) / width)


def write_report(ctx, passed: bool, checks: dict[str, bool], agent_survival: float, **extra) -> dict:
    """The parts of a validate report the study reads: the gate and native survival."""
    report = {"gate": {"passed": passed, "checks": checks}, **extra,
              "survival": {"native": {"policies": {"agent": {"survival_rate": agent_survival},
                                                   "rule_based": {"survival_rate": RULE_SURVIVAL}}}}}
    (ctx.out_dir / "report.json").write_text(json.dumps(report))
    return {"metrics": {}}


def train_metrics(ctx) -> dict:
    """The train stage's summary metrics, as the validate stand-ins read them."""
    return json.loads((ctx.inputs["train"] / "stage.json").read_text())["summary"]["metrics"]


class FakeTrain:
    """``checkpoints`` held-out evaluations whose survival is :func:`score` (``rising``: reached
    only at the last checkpoint, so the median pruner has a curve to cut)."""

    name = "train"
    needs = ("twin",)
    resumable = True

    def __init__(self, checkpoints: int = 4, width: float = 3.0, rising: bool = True):
        self.checkpoints, self.width, self.rising = checkpoints, width, rising

    def config_key(self, mission):
        return mission.train

    def run(self, ctx):
        lr = ctx.mission.train.learning_rate
        best = score(lr, self.width)
        seed_dir = ctx.out_dir / "checkpoints" / "seed-0"
        seed_dir.mkdir(parents=True, exist_ok=True)
        delay = float(os.environ.get(STEP_ENV, "0"))
        for k in range(self.checkpoints):
            time.sleep(delay)
            survival = best * (k + 1) / self.checkpoints if self.rising else best
            ev = {"survival_rate": survival, "mean_return": best}
            write_json_atomic(seed_dir / f"ckpt-{k * 100:09d}.json", {"evaluation": ev})
            ctx.progress.log(f"train: checkpoint {k}")
        return {"metrics": {"survival_rate": best, "mean_return": best, "lr": lr,
                            "rule_based_survival": RULE_SURVIVAL}}
