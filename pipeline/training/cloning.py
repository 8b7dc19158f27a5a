"""The behaviour-cloning loop both warm starts share (feed-forward and recurrent actors):
Adam on the teacher's labels' negative log-likelihood, shuffled mini-batches, one progress
bar. Each caller says how its student scores a batch and measures its own held-out fit."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from pipeline.progress import Progress

if TYPE_CHECKING:
    from schemas.train_settings import WarmStart


def clone_epochs(
    policy: Any, params: list, train: Any, gen: Any, per_batch: int, nll: Callable[[Any], Any],
    ws: WarmStart, progress: Progress | None = None,
) -> float:
    """Minimise ``nll(idx)`` (the mean negative log-likelihood of the teacher's labels on the
    rows ``idx``) with Adam over ``params`` for ``ws.epochs`` shuffled passes over ``train``
    in batches of ``per_batch`` rows; return the last epoch's mean loss. The policy is left in
    evaluation mode."""
    import torch

    opt = torch.optim.Adam(params, lr=ws.learning_rate)
    bar = progress.task("warm start: cloning", total=ws.epochs) if progress else None
    policy.set_training_mode(True)
    loss_value = float("nan")
    for epoch in range(ws.epochs):
        perm = train[torch.randperm(len(train), generator=gen)]
        total, count = 0.0, 0
        for i in range(0, len(perm), per_batch):
            idx = perm[i:i + per_batch]
            loss = nll(idx)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * len(idx)
            count += len(idx)
        loss_value = total / max(count, 1)
        if bar is not None:
            bar.update(epoch + 1)
    if bar is not None:
        bar.done()
    policy.set_training_mode(False)
    return loss_value
