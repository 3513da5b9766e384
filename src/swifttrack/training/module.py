"""The Lightning module: manual optimisation so every balancer (loss-space or
gradient-space, torchjd) owns the backward pass.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import lightning.pytorch as pl
import numpy as np
import torch

from swifttrack.losses import decode_prediction
from swifttrack.models.mirror import averaged, flip_images, random_flips, unflip_outputs, views
from swifttrack.training.evaluate import pose_box_errors


class NonFiniteLossError(FloatingPointError):
    """A training loss became NaN or infinite."""


def _fp32(x: torch.Tensor) -> torch.autocast:
    """A context that turns autocast off on ``x``'s device: what follows the network
    (losses, decoding, metrics) stays fp32 under ``trainer.precision=bf16``."""
    return torch.autocast(x.device.type, enabled=False)


class SwiftTrackModule(pl.LightningModule):
    """SwiftTrack + loss + balancer, trained with Adam.

    Args:
        model: the :class:`swifttrack.models.SwiftTrack` network.
        loss: a pair loss returning named components.
        balancer: a :class:`swifttrack.losses.Balancer` (a module: its learnable
            parameters, e.g. uncertainty's log-variances, join the optimizer).
        val_names: names of the validation dataloaders, in order (``ssf``, ...).
        lr: Adam learning rate; weight_decay: Adam weight decay (both from ``trainer``:
            the config holds the one default of every number, so none here).
        head_lr_scale: the heads' last layers learn at ``lr * head_lr_scale``. Adam moves
            every weight by about ``lr`` a step whatever its gradient, so a head reading
            512 features moves its output by ~512 lr a step, far more than its targets
            (motions of ~0.01 crop widths): at a full ``lr`` the heads thrash around "no
            motion" and the network sits on the copy-the-input plateau. Equivalent, for
            Adam, to scaling the head outputs by ``head_lr_scale``.
        channels_last: feed channels-last inputs and keep the weights channels-last (with
            bf16 precision).
        grad_clip_norm: clip the network's gradient norm to this value (None: no clipping).
        compile: train through ``torch.compile`` of the network (validation, evaluation
            and the saved weights stay the eager network's; the parameters are shared).
        lr_schedule: ``constant``, or ``cosine``: every group's learning rate falls from its
            own to ``lr_min_scale`` times it over ``max_steps`` optimizer steps (a half
            cosine), so the last steps of a fixed budget average out Adam's noise.
        max_steps: the step budget the cosine spans (needed for ``cosine``).
        lr_min_scale: the cosine's final learning rate as a fraction of the first.
        flip: mirror each training pair left-right and top-bottom at random (probability
            1/2 each) and mirror the outputs back before the loss
            (:mod:`swifttrack.models.mirror`). Validation draws no flips; how the
            network is evaluated is ``model.mirror`` (:meth:`forward`).
    """

    def __init__(
        self,
        model: torch.nn.Module,
        loss: torch.nn.Module,
        balancer: torch.nn.Module,
        val_names: Sequence[str],
        *,
        lr: float,
        weight_decay: float,
        head_lr_scale: float,
        channels_last: bool = False,
        grad_clip_norm: float | None = None,
        compile: bool = False,
        lr_schedule: str,
        max_steps: int,
        lr_min_scale: float,
        flip: bool = False,
    ):
        super().__init__()
        self.automatic_optimization = False
        self.model = model
        self.loss = loss
        self.balancer = balancer
        self.val_names = list(val_names)
        self.lr = lr
        self.weight_decay = weight_decay
        self.head_lr_scale = head_lr_scale
        self.lr_schedule, self.max_steps, self.lr_min_scale = lr_schedule, max_steps, lr_min_scale
        self.channels_last = channels_last
        self.grad_clip_norm = grad_clip_norm
        self.flip = bool(flip)
        if channels_last:
            model.to(memory_format=torch.channels_last)
        # Kept off the module's attributes: a registered submodule would add its own copy
        # of every parameter name to the state dict. dynamic=False: a training run sees two
        # batch shapes (the batch and an epoch's last, smaller one), one graph each.
        self._train_net: list[torch.nn.Module] = [
            torch.compile(model, dynamic=False) if compile else model
        ]
        self.shared_params = list(model.backbone.parameters()) + list(model.fc.parameters())
        self.task_params = list(model.heads.parameters())
        self._train_sums: dict[str, float] = {}
        self._train_n = 0
        self._val: dict[str, dict[str, list]] = {}
        self.epoch_metrics: dict[str, float] = {}

    @classmethod
    def from_config(
        cls, cfg, model: torch.nn.Module, loss: torch.nn.Module, balancer: torch.nn.Module,
        val_names: Sequence[str], *, channels_last: bool = False, compile: bool = False,
    ) -> SwiftTrackModule:  # fmt: skip
        """The module a training config asks for: the optimiser's settings from
        ``cfg.trainer``, the training flips from ``cfg.augmentation.flip``; ``channels_last``
        and ``compile`` are what ``trainer.precision`` and ``trainer.compile`` resolved to
        on this machine."""
        t = cfg.trainer
        return cls(
            model, loss, balancer, val_names,
            lr=float(t.lr), weight_decay=float(t.weight_decay),
            head_lr_scale=float(t.head_lr_scale), lr_schedule=str(t.lr_schedule),
            max_steps=int(t.max_steps), lr_min_scale=float(t.lr_min_scale),
            grad_clip_norm=None if t.grad_clip_norm is None else float(t.grad_clip_norm),
            channels_last=channels_last, compile=compile, flip=bool(cfg.augmentation.flip),
        )  # fmt: skip

    def configure_optimizers(self):
        heads = {id(p) for p in self.model.heads.parameters()}
        trunk = [p for p in self.model.parameters() if id(p) not in heads]
        groups = [
            {"params": trunk + list(self.balancer.parameters())},
            {"params": list(self.model.heads.parameters()), "lr": self.lr * self.head_lr_scale},
        ]
        opt = torch.optim.Adam(groups, lr=self.lr, weight_decay=self.weight_decay)
        if self.lr_schedule == "constant":
            return opt
        if not self.max_steps or self.lr_min_scale is None:
            raise ValueError("lr_schedule='cosine' needs max_steps and lr_min_scale")
        total, floor = int(self.max_steps), float(self.lr_min_scale)

        def factor(step: int) -> float:
            t = min(step, total) / total
            return floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * t))

        return [opt], [torch.optim.lr_scheduler.LambdaLR(opt, factor)]

    def forward(self, image: torch.Tensor) -> dict[str, torch.Tensor]:
        """The network on ``image`` (B, 6, S, S); in eval mode as it is evaluated
        (mirror-averaged where ``model.mirror``)."""

        def net(x: torch.Tensor) -> dict[str, torch.Tensor]:
            if self.channels_last:
                x = x.contiguous(memory_format=torch.channels_last)
            return self.model(x)

        if not self.training:
            return averaged(net, views(self.model))(image)
        return net(image)

    def training_step(self, batch, batch_idx):
        opt = self.optimizers()
        total, values, weights = self.train_step(batch, opt)
        sched = self.lr_schedulers()
        if sched is not None:  # manual optimization: the schedule steps with the optimizer
            sched.step()
        B = batch["image"].shape[0]
        for k, v in values.items():
            self._train_sums[f"train/{k}"] = self._train_sums.get(f"train/{k}", 0.0) + v * B
        for k, w in weights.items():
            self._train_sums[f"train/weight_{k}"] = (
                self._train_sums.get(f"train/weight_{k}", 0.0) + float(w) * B
            )
        self._train_sums["train/total"] = self._train_sums.get("train/total", 0.0) + total * B
        self._train_n += B
        self.log("loss", total, prog_bar=True, on_step=True, on_epoch=False, batch_size=B)

    def train_step(
        self, batch: dict, opt: torch.optim.Optimizer
    ) -> tuple[float, dict[str, float], dict[str, float]]:
        """One optimizer step on ``batch``: forward, loss, the balancer's backward, clip, Adam.

        What :meth:`training_step` runs, without Lightning (the training benchmark times it).

        Returns:
            the balanced total loss, the loss components and the balancer's weights.
        """
        opt.zero_grad(set_to_none=True)
        image = batch["image"]
        signs = None
        if self.flip:
            signs = random_flips(image.shape[0]).to(image.device)
            image = flip_images(image, signs)
        if self.channels_last:
            image = image.contiguous(memory_format=torch.channels_last)
        out = self._train_net[0](image)
        if signs is not None:
            out = unflip_outputs(out, signs)
        with _fp32(image):  # under bf16 autocast only the network runs in bf16
            losses = self.loss({k: v.float() for k, v in out.items()}, batch)
        values = {k: float(v.detach()) for k, v in losses.items()}
        if not all(math.isfinite(v) for v in values.values()):
            raise NonFiniteLossError(
                f"non-finite training loss at epoch {self.current_epoch}, step "
                f"{self.global_step}: {values}"
            )
        weights = self.balancer.backward(
            losses, shared_params=self.shared_params, task_params=self.task_params
        )
        if self.grad_clip_norm:
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.grad_clip_norm)
        opt.step()
        with torch.no_grad():  # the uncertainty balancer's log-variances need no graph here
            total = float(self.balancer.total({k: v.detach() for k, v in losses.items()}))
        return total, values, {k: float(w) for k, w in weights.items()}

    def on_train_epoch_end(self) -> None:
        epoch_end = getattr(self.balancer, "epoch_end", None)
        if callable(epoch_end):
            epoch_end()

    def on_validation_epoch_start(self) -> None:
        self._val = {name: {} for name in self.val_names}

    def validation_step(self, batch, batch_idx, dataloader_idx: int = 0):
        name = self.val_names[dataloader_idx]
        out = self(batch["image"])
        with _fp32(batch["image"]):  # losses, decoding and errors in fp32 under bf16 too
            out = {k: v.float() for k, v in out.items()}
            losses = self.loss(out, batch)
            # The validation loss uses the loss's own weights (fixed), comparable across
            # balancers.
            own = self.loss.weights
            loss = sum(float(own[k]) * float(v) for k, v in losses.items())
            dec = decode_prediction(
                out, batch["box_prev"], batch["R_prev"], batch["t_prev"], batch["K"], batch["crop"]
            )
            err = pose_box_errors(dec["box_cxcywh"], dec["R"], dec["t"], batch)
        acc = self._val[name]
        B = batch["image"].shape[0]
        acc.setdefault("loss", []).append(loss * B)
        acc.setdefault("n", []).append(B)
        for k, v in err.items():
            acc.setdefault(k, []).append(v.detach().cpu().numpy())

    def on_validation_epoch_end(self) -> None:
        # Validation runs every ``trainer.val_every_steps`` optimizer steps: the training means
        # are over the steps since the previous validation, logged with the same step.
        if self._train_n:
            self.epoch_metrics.update({k: v / self._train_n for k, v in self._train_sums.items()})
        self._train_sums, self._train_n = {}, 0
        for name, acc in self._val.items():
            if not acc:
                continue
            n = float(np.sum(acc["n"]))
            self.epoch_metrics[f"val/{name}_loss"] = float(np.sum(acc["loss"]) / n)
            self.epoch_metrics[f"epoch/{name}/iou"] = 100.0 * float(
                np.mean(np.concatenate(acc["iou"]))
            )
            self.epoch_metrics[f"epoch/{name}/add"] = float(np.mean(np.concatenate(acc["add"])))
            self.epoch_metrics[f"epoch/{name}/adds"] = float(np.mean(np.concatenate(acc["adds"])))
        if "val/s10f_loss" in self.epoch_metrics:
            self.epoch_metrics["val_loss"] = self.epoch_metrics["val/s10f_loss"]
            self.log("val_loss", self.epoch_metrics["val_loss"], prog_bar=True)
