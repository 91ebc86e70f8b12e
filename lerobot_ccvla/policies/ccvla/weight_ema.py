"""Exponential moving average of a policy's trainable weights (``--policy.ema_decay``).

openpi trains π0 with an EMA of the parameters (decay 0.99) and ships the average; lerobot's ``pi0`` does
not. This keeps a shadow copy of every trainable parameter, updated after each optimizer step through the
``policy.update()`` hook that ``lerobot-train`` calls, with the usual warm-up so a short run (a 1000-step
stage II) is not dominated by its initial weights::

    d_n = min(decay, (1 + n) / (10 + n)),   shadow <- d_n · shadow + (1 - d_n) · param   (n = updates so far)

Checkpoints store the average in ``model.safetensors`` (what ``lerobot-eval`` and ``--policy.init_from``
load) and the raw weights the optimizer was moving in :data:`ONLINE_WEIGHTS_FILE`, so that
``lerobot-train --resume`` continues from them (the first ``policy.train()`` after loading swaps them in and
makes the loaded average the shadow again).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import save_file
from torch import nn

# Written next to model.safetensors when the EMA is on: the online (non-averaged) trainable weights.
ONLINE_WEIGHTS_FILE = "ema_online_weights.safetensors"
_STEPS_KEY = "ema_updates"
logger = logging.getLogger(__name__)


def check_ema_decay(decay: float | None) -> None:
    """``decay`` is None (off) or a finite number in (0, 1); raises ``ValueError`` naming the bad value."""
    if decay is None:
        return
    if not (isinstance(decay, int | float) and math.isfinite(decay) and 0.0 < decay < 1.0):
        raise ValueError(
            f"ema_decay={decay!r} must be in (0, 1) (openpi's pi0: 0.99), or None to train without an EMA"
        )


def warmed_decay(decay: float, updates: int) -> float:
    """The decay used for update number ``updates`` (0-based): ``min(decay, (1 + n) / (10 + n))``."""
    return min(decay, (1.0 + updates) / (10.0 + updates))


class WeightEMA:
    """Shadow copies of ``module``'s trainable parameters (by name), updated in place without autograd.

    Bound to the parameters trainable when it is made (stage II's frozen VLM is not tracked: it does not
    change); one fused ``lerp`` over all of them per update. Unlike ``torch.optim.swa_utils.AveragedModel``
    it copies only those parameters, not the whole module, and swaps them in for saving.
    """

    def __init__(self, module: nn.Module, decay: float, updates: int = 0) -> None:
        check_ema_decay(decay)
        self.decay = float(decay)
        self.updates = int(updates)
        self.params: dict[str, nn.Parameter] = {n: p for n, p in module.named_parameters() if p.requires_grad}
        self.shadow: dict[str, torch.Tensor] = {n: p.detach().clone() for n, p in self.params.items()}

    @torch.no_grad()
    def update(self) -> float:
        """Fold the current weights into the average; returns the decay used."""
        d = warmed_decay(self.decay, self.updates)
        torch._foreach_lerp_(list(self.shadow.values()), [p.detach() for p in self.params.values()], 1.0 - d)
        self.updates += 1
        return d

    @torch.no_grad()
    def _swap(self) -> None:
        for name, avg in self.shadow.items():
            tmp = self.params[name].detach().clone()
            self.params[name].copy_(avg)
            avg.copy_(tmp)

    @contextmanager
    def averaged(self) -> Iterator[None]:
        """Within the block the module holds the averaged weights; the online ones come back after it."""
        self._swap()
        try:
            yield
        finally:
            self._swap()

    def save_online(self, directory: Path) -> Path:
        """Write the online trainable weights and the update count to ``directory/ONLINE_WEIGHTS_FILE``."""
        tensors = {n: p.detach().cpu().contiguous() for n, p in self.params.items()}
        path = Path(directory) / ONLINE_WEIGHTS_FILE
        save_file(tensors, str(path), metadata={_STEPS_KEY: str(self.updates), "decay": repr(self.decay)})
        return path


def load_online(path: Path) -> tuple[dict[str, torch.Tensor], int]:
    """Read :data:`ONLINE_WEIGHTS_FILE`: (name → tensor, EMA updates so far)."""
    with safe_open(str(path), framework="pt") as f:
        updates = int((f.metadata() or {}).get(_STEPS_KEY, 0))
        return {k: f.get_tensor(k) for k in f.keys()}, updates  # noqa: SIM118 - safe_open has no __iter__


@torch.no_grad()
def resume_online(
    module: nn.Module, decay: float, online: dict[str, torch.Tensor], updates: int
) -> WeightEMA:
    """``module`` holds a checkpoint's averaged weights: make them the shadow and load ``online`` into it.

    Raises ``ValueError`` if ``online`` is not exactly this model's trainable parameters, by name and shape
    (the file belongs to another configuration).
    """
    ema = WeightEMA(module, decay, updates)  # the shadow = the loaded average
    bad = sorted(set(online) ^ set(ema.params))
    bad += [n for n, t in online.items() if n in ema.params and tuple(ema.params[n].shape) != tuple(t.shape)]
    if bad:
        raise ValueError(
            f"{ONLINE_WEIGHTS_FILE} does not match this model ({len(bad)} tensors, e.g. {bad[:3]}): it was "
            "saved by another configuration; delete it to resume from the averaged weights"
        )
    for name, tensor in online.items():
        ema.params[name].copy_(tensor.to(device=ema.params[name].device, dtype=ema.params[name].dtype))
    return ema


class WeightEMAPolicyMixin:
    """The EMA hooks of a lerobot policy whose ``config`` has ``ema_decay`` (put it before the policy base).

    * ``update()``: ``lerobot-train`` calls it after every optimizer step (lerobot's hook for policies with
      internal buffers); the first call starts the average.
    * ``_save_pretrained``: ``model.safetensors`` gets the average, :data:`ONLINE_WEIGHTS_FILE` the online
      weights and the update count.
    * ``stash_online_weights(dir)`` (call it when loading a checkpoint) and ``train()``: the first switch to
      training mode after loading swaps the online weights back in, so ``--resume`` continues the run;
      evaluation never calls ``train()`` and keeps the average.
    """

    _ema: WeightEMA | None = None
    _pending_online: Path | None = None

    def update(self) -> None:
        decay = self.config.ema_decay  # type: ignore[attr-defined]
        if decay is None:
            return
        if self._ema is None:
            self._ema = WeightEMA(self, decay)  # type: ignore[arg-type]
        self._ema.update()

    def stash_online_weights(self, checkpoint_dir: Path) -> None:
        """Remember ``checkpoint_dir``'s online weights, if it has them and this config keeps an EMA."""
        path = Path(checkpoint_dir) / ONLINE_WEIGHTS_FILE
        if self.config.ema_decay is not None and path.is_file():  # type: ignore[attr-defined]
            self._pending_online = path

    def train(self, mode: bool = True):  # noqa: ANN201 - nn.Module.train's signature
        super().train(mode)  # type: ignore[misc]
        if mode and self._pending_online is not None:
            online, updates = load_online(self._pending_online)
            self._ema = resume_online(self, self.config.ema_decay, online, updates)  # type: ignore[arg-type, attr-defined]
            logger.info("ema: resumed %s after %d EMA updates", self._pending_online, updates)
            self._pending_online = None
        return self

    def _save_pretrained(
        self, save_directory: Path, state_dict: dict[str, torch.Tensor] | None = None
    ) -> None:
        if self._ema is None or state_dict is not None:  # a pre-gathered (FSDP) state dict is saved as given
            if self._ema is not None:
                logger.warning("ema: a pre-gathered state dict is saved as given, without the average")
            super()._save_pretrained(save_directory, state_dict)  # type: ignore[misc]
            return
        with self._ema.averaged():
            super()._save_pretrained(save_directory)  # type: ignore[misc]
        self._ema.save_online(Path(save_directory))
