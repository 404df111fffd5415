"""The clip classifier's training loop: seeded, early-stopped on held-out trials, DDP-ready.

One loop serves a laptop and a cluster: when the process runs under
``torchrun`` (``WORLD_SIZE`` > 1) it joins the process group (gloo on CPU,
nccl on GPUs), wraps the model in DistributedDataParallel and trains on
its shard of each epoch's shuffled examples; validation losses are summed
over all processes so every process takes the same early-stopping decision
and ends with the same weights. Nothing else changes.

Each epoch draws fresh frame indices for every example (start jitter,
variable frame rate), so augmentation costs no extra pass over the data.
"""

from __future__ import annotations

import copy
import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

ProgressCallback = Callable[[int, int], None]


@dataclass(frozen=True)
class Example:
    """One training clip source: a prepared trial, its target, and for single-action clips the frame range."""

    trial: int
    target: np.ndarray
    group: int  # examples of one trial share a group: they stay on the same side of the split
    segment: tuple[int, int] | None = None


@dataclass
class TrainSettings:
    epochs: int = 20
    batch_size: int = 8
    lr: float = 1e-3
    weight_decay: float = 1e-4
    patience: int = 4
    seed: int = 0
    threads: int | None = None
    show_progress: bool = True
    balance: bool = True


@dataclass
class TrainResult:
    train_loss: list[float] = field(default_factory=list)
    val_loss: list[float] = field(default_factory=list)
    best_epoch: int = -1
    stopped_early: bool = False
    world_size: int = 1


def distributed_context() -> tuple[int, int]:
    """(rank, world size); joins the process group when launched by torchrun and not joined yet."""
    import torch.distributed as dist

    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1
    if not dist.is_initialized():
        backend = "nccl" if torch.cuda.is_available() and os.environ.get("TASKMON_DDP_BACKEND") != "gloo" else "gloo"
        dist.init_process_group(backend=backend)
    return dist.get_rank(), dist.get_world_size()


def split_groups(groups: Sequence[int], labels: Sequence[int], val_fraction: float, seed: int
                 ) -> tuple[set[int], set[int]]:
    """Stratified split of trial groups into train / validation (each class keeps >= 1 training trial)."""
    rng = np.random.default_rng(seed)
    by_label: dict[int, list[int]] = {}
    for g, y in zip(groups, labels):
        by_label.setdefault(int(y), [])
        if g not in by_label[int(y)]:
            by_label[int(y)].append(g)
    train, val = set(), set()
    for _, members in sorted(by_label.items()):
        members = list(members)
        rng.shuffle(members)
        n_val = int(round(val_fraction * len(members)))
        n_val = min(n_val, len(members) - 1)
        val.update(members[:n_val])
        train.update(members[n_val:])
    return train, val


def loss_function(loss: str, targets: Sequence[np.ndarray], balance: bool) -> nn.Module:
    """BCE per failure mode (multi-label) or cross-entropy (multi-class), optionally class-balanced."""
    stacked = np.stack(targets) if len(targets) else np.zeros((0, 1), dtype=np.float32)
    if loss == "multilabel":
        if not balance or len(stacked) == 0:
            return nn.BCEWithLogitsLoss()
        pos = stacked.sum(axis=0)
        weight = np.clip((len(stacked) - pos) / np.maximum(pos, 1.0), 1.0, 10.0)
        return nn.BCEWithLogitsLoss(pos_weight=torch.tensor(weight, dtype=torch.float32))
    if not balance or len(stacked) == 0:
        return _CrossEntropyOnOneHot(None)
    counts = stacked.sum(axis=0)
    weight = np.where(counts > 0, len(stacked) / np.maximum(counts * len(counts), 1.0), 0.0)
    return _CrossEntropyOnOneHot(torch.tensor(np.clip(weight, 0.0, 10.0), dtype=torch.float32))


class _CrossEntropyOnOneHot(nn.Module):
    def __init__(self, weight: torch.Tensor | None) -> None:
        super().__init__()
        self.loss = nn.CrossEntropyLoss(weight=weight)

    def forward(self, logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        return self.loss(logits, target.argmax(dim=1))


def head_loss(criterion: nn.Module, head_logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Sum of one loss per head: late-fused heads learn as if trained separately."""
    return sum(criterion(head_logits[h], target) for h in range(head_logits.shape[0]))


def train_classifier(model: nn.Module, examples: Sequence[Example], val_examples: Sequence[Example],
                     make_inputs: Callable[[Example, np.random.Generator | None], Mapping[str, torch.Tensor]],
                     criterion: nn.Module, settings: TrainSettings,
                     progress: ProgressCallback | None = None) -> TrainResult:
    """Train ``model`` in place; it ends with the weights of the best validation epoch.

    ``make_inputs(example, rng)`` builds one clip's inputs (rng None for the
    deterministic validation clip). Without validation examples, the last
    epoch's weights are kept and no early stopping happens.
    """
    import torch.distributed as dist

    rank, world = distributed_context()
    if settings.threads:
        torch.set_num_threads(int(settings.threads))
    torch.manual_seed(settings.seed)
    net: nn.Module = model
    if world > 1:
        from torch.nn.parallel import DistributedDataParallel

        net = DistributedDataParallel(model)
    optimiser = torch.optim.AdamW(model.parameters(), lr=settings.lr, weight_decay=settings.weight_decay)
    result = TrainResult(world_size=world)
    best = math.inf
    best_state = copy.deepcopy(model.state_dict())
    waited = 0
    per_rank = len(examples) // world if world > 1 else len(examples)
    steps_per_epoch = max(1, math.ceil(per_rank / settings.batch_size))
    bar = None
    if settings.show_progress and rank == 0 and progress is None:  # taskmon fit draws its own bar
        from tqdm import tqdm

        bar = tqdm(total=settings.epochs * steps_per_epoch, desc="video_classifier", unit="batch", leave=False)
    total_steps = settings.epochs * steps_per_epoch
    step = 0
    for epoch in range(settings.epochs):
        order = np.random.default_rng([settings.seed, epoch]).permutation(len(examples))
        mine = order[rank::world][:per_rank] if world > 1 else order
        rng = np.random.default_rng([settings.seed, epoch, rank, 1])
        net.train()
        losses = []
        for b in range(0, len(mine), settings.batch_size):
            batch = [examples[i] for i in mine[b:b + settings.batch_size]]
            inputs = _stack([make_inputs(e, rng) for e in batch])
            target = torch.from_numpy(np.stack([e.target for e in batch]))
            loss = head_loss(criterion, net(inputs), target)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            losses.append(float(loss.detach()))
            step += 1
            if bar is not None:
                bar.update(1)
            if progress is not None:
                progress(step, total_steps)
        result.train_loss.append(float(np.mean(losses)) if losses else float("nan"))
        if not val_examples:
            result.best_epoch = epoch
            best_state = copy.deepcopy(model.state_dict())
            continue
        val = evaluate_loss(model, val_examples, make_inputs, criterion, settings.batch_size, rank, world)
        result.val_loss.append(val)
        if bar is not None:
            bar.set_postfix(epoch=epoch, train=f"{result.train_loss[-1]:.3f}", val=f"{val:.3f}")
        if val < best - 1e-4:
            best, waited, result.best_epoch = val, 0, epoch
            best_state = copy.deepcopy(model.state_dict())
        else:
            waited += 1
            if waited >= settings.patience:
                result.stopped_early = True
                break
    if bar is not None:
        bar.close()
    model.load_state_dict(best_state)
    model.eval()
    if world > 1:
        dist.barrier()
    return result


@torch.no_grad()
def evaluate_loss(model: nn.Module, examples: Sequence[Example],
                  make_inputs: Callable[[Example, np.random.Generator | None], Mapping[str, torch.Tensor]],
                  criterion: nn.Module, batch_size: int, rank: int = 0, world: int = 1) -> float:
    """Mean validation loss over all processes' shards (deterministic clips)."""
    import torch.distributed as dist

    model.eval()
    mine = list(range(len(examples)))[rank::world]
    total = torch.zeros(2, dtype=torch.float64)
    for b in range(0, len(mine), batch_size):
        batch = [examples[i] for i in mine[b:b + batch_size]]
        inputs = _stack([make_inputs(e, None) for e in batch])
        target = torch.from_numpy(np.stack([e.target for e in batch]))
        total[0] += float(head_loss(criterion, model(inputs), target)) * len(batch)
        total[1] += len(batch)
    if world > 1:
        dist.all_reduce(total)
    return float(total[0] / max(float(total[1]), 1.0))


def _stack(items: Sequence[Mapping[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    return {k: torch.stack([it[k] for it in items]) for k in items[0]}
