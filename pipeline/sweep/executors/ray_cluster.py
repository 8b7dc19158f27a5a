"""The Ray executor: each trial is a Ray task that runs :func:`pipeline.sweep.executors.worker.run_trial`.

Ray tasks (not Tune): a trial is already a whole training stage with its own checkpoints,
resume and evaluation, so all a trial needs from Ray is placement (``num_cpus`` per trial) and
fault tolerance. A worker process that dies mid-trial (killed, OOM, node lost) is a *system*
failure: Ray resubmits the task (``max_retries``), and the new attempt's ``run_pipeline`` finds
the killed attempt's partial train dir on the shared storage and resumes from its last
checkpoint. Errors a retry cannot fix (a bad setting, a failing stage) come back as a ``failed``
outcome and are not retried (``retry_exceptions=False``). Ray is imported here only.

Without an address a private local Ray instance is started (``num_cpus`` of this machine, a
small object store) and shut down at the end; with one (``127.0.0.1:6379``, ``auto``, or
``ray://host:10001``) the sweep joins that cluster and leaves it running.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pipeline.sweep.executors.worker import read_attempts, run_trial
from pipeline.sweep.trial import TrialOutcome
from schemas.errors import ConfigError, Problem

if TYPE_CHECKING:
    from pipeline.stages.base import Stage
    from pipeline.sweep.trial import Trial

#: [bytes] Object store of a Ray instance this executor starts (trials pass only small records).
OBJECT_STORE_BYTES = 100 * 1024 * 1024
#: Set to 0, Ray treats this host as single-node and binds its node to 127.0.0.1.
LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


def import_ray(local: bool = False) -> Any:
    """Import Ray, or say how to install it.

    Args:
        local: A private single-node instance will be started: keep Ray on the loopback
            address (Ray otherwise picks the address of the default route, even for one node).
    """
    if local and "ray" not in sys.modules:
        os.environ.setdefault(LOOPBACK_ENV, "0")
    try:
        import ray
    except ModuleNotFoundError as exc:
        raise ConfigError(
            [
                Problem(
                    "--executor ray", "",
                    "Ray is not installed in this environment; hint: pip install -e '.[ray]' "
                    "(or run with the default --executor local)",
                )
            ]
        ) from exc
    return ray


def _remote_trial(
    trial: Trial, trials_root: str, stages: Sequence[Stage] | None, run_id: str
) -> TrialOutcome:
    return run_trial(trial, trials_root, stages, run_id)


class RayExecutor:
    """Run trials as Ray tasks on a local instance or an existing cluster.

    Args:
        address: Cluster address (``host:port``, ``auto``, ``ray://...``); None starts a local
            Ray instance for this sweep.
        cpus_per_trial: CPUs Ray reserves for each trial (its placement; torch threads are the
            mission's ``train.torch_threads``).
        gpus_per_trial: GPUs Ray reserves for each trial.
        memory_per_trial: [bytes] Memory Ray reserves for each trial (0: no reservation).
        max_retries: Resubmissions of a trial whose worker died.
        num_cpus: CPUs of a local instance (default: this machine's).
        object_store_bytes: [bytes] Object store of a local instance.
    """

    def __init__(
        self,
        address: str | None = None,
        cpus_per_trial: float = 1.0,
        gpus_per_trial: float = 0.0,
        memory_per_trial: int = 0,
        max_retries: int = 3,
        num_cpus: int | None = None,
        object_store_bytes: int = OBJECT_STORE_BYTES,
    ):
        for name, value in (
            ("--cpus-per-trial", cpus_per_trial), ("--gpus-per-trial", gpus_per_trial),
            ("--max-retries", max_retries), ("memory_per_trial", memory_per_trial),
        ):
            if value < 0:
                raise ConfigError(
                    [Problem("--executor ray", name, f"expected a number >= 0, got {value}")]
                )
        if address is not None and num_cpus is not None:
            raise ConfigError(
                [Problem("--executor ray", "num_cpus", "sets the size of a local instance; "
                         "a cluster given by --address has its own")]
            )
        self.ray = import_ray(local=address is None)
        self.address = address
        self.cpus_per_trial = float(cpus_per_trial)
        self.gpus_per_trial = float(gpus_per_trial)
        self.memory_per_trial = int(memory_per_trial)
        self.max_retries = int(max_retries)
        self.num_cpus = num_cpus
        self.object_store_bytes = int(object_store_bytes)

    def describe(self) -> dict[str, Any]:
        return {
            "kind": "ray",
            "ray_version": self.ray.__version__,
            "address": self.address or "local instance",
            "cpus_per_trial": self.cpus_per_trial,
            "gpus_per_trial": self.gpus_per_trial,
            "max_retries": self.max_retries,
        }

    def _connect(self) -> bool:
        ray = self.ray
        if ray.is_initialized():
            return False
        try:
            if self.address is None:
                ray.init(
                    address="local",  # a private instance, even if a cluster runs here
                    num_cpus=self.num_cpus,
                    object_store_memory=self.object_store_bytes,
                    include_dashboard=False,
                    log_to_driver=False,
                    configure_logging=False,
                )
            else:
                ray.init(address=self.address, log_to_driver=False, configure_logging=False)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            where = self.address or "a local instance"
            raise ConfigError(
                [
                    Problem(
                        "--address", "", f"cannot start or join Ray at {where}: {exc}; hint: "
                        "check `ray status --address ADDR` on the head node",
                    )
                ]
            ) from exc
        return True

    def run_trials(
        self,
        trials: list[Trial],
        trials_root: Path,
        stages: Sequence[Stage],
        log: Callable[[str], None],
        run_id: str = "",
    ) -> list[TrialOutcome]:
        ray = self.ray
        started_here = self._connect()
        try:
            options: dict[str, Any] = {
                "num_cpus": self.cpus_per_trial,
                "num_gpus": self.gpus_per_trial,
                "max_retries": self.max_retries,
                "retry_exceptions": False,
            }
            if self.memory_per_trial:
                options["memory"] = self.memory_per_trial
            task = ray.remote(_remote_trial)
            root = str(Path(trials_root).absolute())
            refs = {}
            t0 = time.time()
            for trial in trials:
                ref = task.options(name=f"trial-{trial.trial_id}", **options).remote(
                    trial, root, list(stages), run_id
                )
                refs[ref] = trial
            log(f"{len(trials)} trials submitted to Ray ({self.describe()['address']})")
            outcomes: dict[str, TrialOutcome] = {}
            pending = list(refs)
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    trial = refs[ref]
                    try:
                        outcome = ray.get(ref)
                    except ray.exceptions.RayError as exc:
                        # Retries exhausted (or the task could not run): account for it.
                        trial_dir = Path(root) / trial.trial_id
                        attempts = len(read_attempts(trial_dir, run_id))
                        first = (str(exc).splitlines() or [""])[0]
                        outcome = TrialOutcome(
                            trial_id=trial.trial_id,
                            status="failed",
                            run_dir=str(trial_dir),
                            attempts=attempts,
                            wall_s=time.time() - t0,
                            error=f"{type(exc).__name__}: {first} (gave up after {attempts} "
                            f"attempt(s), --max-retries {self.max_retries}; a rerun of the same "
                            "command resumes it from its last checkpoint)",
                        )
                    outcomes[trial.trial_id] = outcome
                    retried = f", {outcome.attempts} attempts" if outcome.attempts > 1 else ""
                    what = outcome.status + (f": {outcome.error}" if outcome.error else "")
                    log(
                        f"trial {trial.trial_id}: {what} ({outcome.wall_s:.1f} s on "
                        f"{outcome.node or '?'}{retried}; {len(outcomes)}/{len(trials)} done)"
                    )
            return [outcomes[t.trial_id] for t in trials]
        finally:
            if started_here:
                ray.shutdown()
