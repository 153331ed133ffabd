"""One fine-tuning step and the state that carries from step to step.

Per optimiser step, on each process: draw ``accumulation`` clips, and for each run the
training forward (``AutoLoopNet``), ``total_loss`` with the current ``w_loop`` and its backward
(gradients accumulate; under DDP they are averaged over the ranks on the last clip); divide by
``accumulation``, so the update uses the mean of the per-clip gradients of all
``accumulation × world_size`` clips; then clip the gradient norm, step AdamW and the schedule,
and feed the controller. The loss is not divided before the backward: DPVO's gradient clip
inside the update operator (±0.01 on activation gradients) is not linear in the loss scale,
and a pre-scaled loss gave a clearly different gradient (norm 32.6 instead of 27.5 on a
test pair of clips).

The clip stream is positional: clip ``k`` of the run (``k = (step·A + m)·W + rank`` for clip
``m`` of the step on ``rank``) is sampled with a generator seeded from ``(seed, k)``, and the
forward's own randomness (patch centres, depth initialisation, edge removal, correlation
dropout) with another seeded from ``(seed, k)``. So a resumed run draws exactly the clips
the uninterrupted one would, and one process with ``accumulation = 2`` sees the same clips
in a step as two processes with ``accumulation = 1``.

The curriculum that sets ``w_loop`` is a callback (``autoloop.curriculum.callback``): the step
asks it for the weight before the forward, hands it each clip's losses, and tells it how the
optimiser step went; what its controller sees, and when, is written there.

A step whose loss (any clip, any rank) or gradient norm is not finite is skipped: no
optimiser step, the agent untouched, the step counted in ``skipped_total``; the schedule
still advances, so the learning rate stays a function of the step index.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import time
from typing import Any, Mapping, Optional, Sequence

import torch

from autoloop.config import to_dict
from autoloop.curriculum import build_controller
from autoloop.curriculum.callback import CurriculumCallback
from autoloop.losses.total import LoopTargets, total_loss
from autoloop.model.blocks import record_gradient_clip
from autoloop.model.network import AutoLoopNet
from autoloop.train.checkpoints import capture_rng, model_state_dict, restore_rng
from autoloop.train.config import TrainConfig
from autoloop.train.diagnostics import DIAGNOSTIC_KEYS, TermGradients
from autoloop.train.distributed import World, all_reduce_sum, broadcast_floats
from autoloop.train.resize import scale_clip, shrink_clip

__all__ = ["Trainer", "build_model", "check_starting_weights", "derived_seed"]


def derived_seed(seed: int, purpose: str, index: int) -> int:
    """A 63-bit seed for the ``index``-th draw of ``purpose`` ("sample", "forward") of a run."""
    digest = hashlib.sha256(f"autoloop-train:{int(seed)}:{purpose}:{int(index)}".encode()).digest()
    return int.from_bytes(digest[:8], "little") & ((1 << 63) - 1)


def check_starting_weights(cfg: TrainConfig) -> None:
    """Raise ``ConfigError`` unless ``cfg.weights`` names a file or ``scratch``."""
    from autoloop.config import ConfigError

    if cfg.weights is None:
        raise ConfigError("no starting weights: pass --weights FILE (dpvo.pth or an AutoLoop checkpoint) "
                          "or --from-scratch (config: weights: scratch)")


def build_model(cfg: TrainConfig, device: torch.device) -> AutoLoopNet:
    """``AutoLoopNet`` from ``cfg.weights`` (strict) or, for ``weights: scratch``, seeded random
    weights; on ``device``, in train mode.

    Raises:
        ConfigError: ``cfg.weights`` is not set (a run must say where it starts).
    """
    from autoloop.model.checkpoint import load_model

    check_starting_weights(cfg)
    torch.manual_seed(cfg.seed)  # same random initialisation on every rank
    model = AutoLoopNet()
    if not cfg.from_scratch:
        model = load_model(cfg.weights, model=model)
    return model.to(device).train()


def _loop_targets(clip: Any, device: torch.device) -> LoopTargets:
    """The clip's loop pairs as loss targets (``Clip.loop_targets``: metric G_ab and its clip scale)."""
    return clip.loop_targets().to(device)


def _to_device(batch: Mapping[str, Any], device: torch.device) -> dict:
    return {k: v.to(device) for k, v in batch.items()}


class Trainer:
    """The model, optimiser, schedule and controller of a run, and :meth:`train_step`.

    Args:
        cfg: the run's config.
        world: this process's place (``autoloop.train.distributed.setup``).
        training_set: the clip source (``autoloop.sampling.TrainingSet``); only
            :meth:`draw_clips` needs it.
    """

    def __init__(self, cfg: TrainConfig, world: World, training_set: Any = None) -> None:
        self.cfg, self.world, self.training_set = cfg, world, training_set
        self.device = world.device
        self.module = build_model(cfg, self.device)
        if world.distributed:
            from torch.nn.parallel import DistributedDataParallel

            ids = [self.device.index] if self.device.type == "cuda" else None
            self.model: torch.nn.Module = DistributedDataParallel(self.module, device_ids=ids)
        else:
            self.model = self.module
        opt = cfg.optimizer
        self.optimizer = torch.optim.AdamW(self.module.parameters(), lr=opt.lr, weight_decay=opt.weight_decay)
        self.scheduler = self._make_scheduler()
        self.curriculum = CurriculumCallback(build_controller(cfg.curriculum, total_steps=cfg.steps, seed=cfg.seed),
                                             agree=lambda w: broadcast_floats(world, [w])[0])
        self.structure_only_steps = cfg.model.structure_only_steps if cfg.from_scratch else 0
        self.step = 0
        self.skipped_total = 0
        self.last_generators: dict[str, torch.Tensor] = {}

    def _make_scheduler(self):
        opt, steps = self.cfg.optimizer, self.cfg.steps
        if opt.schedule == "onecycle":  # DPVO's: OneCycleLR, linear annealing, no momentum cycling
            return torch.optim.lr_scheduler.OneCycleLR(
                self.optimizer, max_lr=opt.lr, total_steps=steps, pct_start=opt.pct_start,
                anneal_strategy=opt.anneal_strategy, cycle_momentum=False, div_factor=opt.div_factor,
                final_div_factor=opt.final_div_factor)
        for group in self.optimizer.param_groups:
            group["lr"] = opt.lr
        return torch.optim.lr_scheduler.LambdaLR(self.optimizer, lambda _: 1.0)

    # ------------------------------------------------------------------ clips
    @property
    def clips_per_step(self) -> int:
        """Clips in one optimiser step over all ranks (the effective batch)."""
        return self.cfg.accumulation * self.world.world_size

    def clip_index(self, step: int, micro: int) -> int:
        """Global index ``k`` of clip ``micro`` of ``step`` on this rank."""
        return (step * self.cfg.accumulation + micro) * self.world.world_size + self.world.rank

    def draw_clips(self, step: Optional[int] = None) -> list:
        """This rank's clips of ``step`` (default: the next step)."""
        step = self.step if step is None else step
        clips = []
        for micro in range(self.cfg.accumulation):
            generator = torch.Generator().manual_seed(derived_seed(self.cfg.seed, "sample", self.clip_index(step, micro)))
            clip = shrink_clip(self.training_set.sample(generator), self.cfg.max_image_width)
            clips.append(scale_clip(clip, self.cfg.image_scale))
            self.last_generators["sample"] = generator.get_state()
        return clips

    def _forward_generator(self, index: int) -> torch.Generator:
        generator = torch.Generator(device=self.device).manual_seed(derived_seed(self.cfg.seed, "forward", index))
        return generator

    # ------------------------------------------------------------------ the step
    @property
    def controller(self):
        """The curriculum's controller (DDPG agent or schedule)."""
        return self.curriculum.controller

    @property
    def w_loop(self) -> float:
        """The loop-loss weight the next step uses."""
        return self.curriculum.weight

    def train_step(self, clips: Sequence[Any], forward_generators: Optional[Sequence[torch.Generator]] = None
                   ) -> dict[str, Any]:
        """One optimiser step on this rank's ``clips``; returns the step's record (same on every rank).

        Args:
            clips: ``accumulation`` clips (``draw_clips``).
            forward_generators: the forward's random source per clip (default: seeded from the
                clip's index in the run); pass the same seeds to repeat a forward exactly.
        """
        if len(clips) != self.cfg.accumulation:
            raise ValueError(f"train_step: expected {self.cfg.accumulation} clips (accumulation), got {len(clips)}")
        t0 = time.perf_counter()
        step = self.step
        structure_only = step < self.structure_only_steps
        w_loop = self.curriculum.before_step(step, structure_only)
        lr = float(self.optimizer.param_groups[0]["lr"])
        self.model.train()
        self.optimizer.zero_grad(set_to_none=True)

        every = self.cfg.diagnostics.every
        term_grads = (TermGradients(list(self.module.parameters()))
                      if every and step % every == 0 and not structure_only else None)
        sums = [0.0, 0.0, 0.0, 0, 0]  # flow, pose, total, loop pairs, non-finite clips
        for micro, clip in enumerate(clips):
            generator = (forward_generators[micro] if forward_generators is not None
                         else self._forward_generator(self.clip_index(step, micro)))
            terms = self._clip_backward(clip, micro == len(clips) - 1, generator, structure_only, w_loop, term_grads)
            values = [float(terms.flow.detach()), float(terms.pose.detach()), float(terms.total.detach()),
                      float(terms.loop.detach())]
            sums = [sums[0] + values[0], sums[1] + values[1], sums[2] + values[2],
                    sums[3] + int(clip.loop_pairs.shape[0]),  # what the data held (also during the warm-up)
                    sums[4] + int(not all(math.isfinite(v) for v in values))]
            self.curriculum.after_losses(terms)

        reduced = all_reduce_sum(self.world, sums)
        n = self.clips_per_step
        flow, pose, total, pairs, nonfinite = reduced[0] / n, reduced[1] / n, reduced[2] / n, reduced[3], reduced[4]
        diagnosed = term_grads.record([p.grad for p in term_grads.params]) if term_grads is not None else {}
        grad_norm = self._mean_and_clip_gradients(len(clips))
        skipped = nonfinite > 0 or not math.isfinite(grad_norm)
        if skipped:
            self.optimizer.zero_grad(set_to_none=True)
            self.skipped_total += 1
        else:
            self.optimizer.step()
        self.scheduler.step()
        curriculum = self.curriculum.after_optimizer_step(
            step, lambda values: all_reduce_sum(self.world, values), skipped=skipped,
            structure_only=structure_only, total_loss=total)
        self.step += 1
        return {
            "step": step, "loss": total, "flow": flow, "pose": pose, "loop": curriculum["loop"],
            "w_loop": curriculum["w_loop"], "next_w_loop": curriculum["next_w_loop"], "lr": lr,
            "grad_norm": grad_norm, "skipped": int(skipped), "skipped_total": self.skipped_total,
            "structure_only": int(structure_only), "clips": self.clips_per_step,
            "loop_clips": curriculum["loop_clips"], "loop_pairs_per_clip": pairs / self.clips_per_step,
            "agent_stepped": curriculum["agent_stepped"],
            **{key: curriculum[key] for key in ("action", "noise", "reward", "critic_loss", "q_value")},
            **{key: diagnosed.get(key) for key in DIAGNOSTIC_KEYS},
            "val_ate_mean": None,  # filled by the run loop after a validation
            "val_ate_relative_mean": None,
            "step_time": time.perf_counter() - t0,
        }

    def _clip_backward(self, clip: Any, last: bool, generator: torch.Generator, structure_only: bool,
                       w_loop: float, term_grads: Optional[TermGradients]):
        """Forward, loss and backward of one clip (gradients accumulate); returns its ``LossTerms``."""
        cfg = self.cfg
        sync = contextlib.nullcontext() if (last or not self.world.distributed) else self.model.no_sync()
        with sync:
            outputs = self.model(**_to_device(clip.batch(), self.device), iterations=cfg.model.iterations,
                                 patches_per_image=cfg.model.patches_per_image,
                                 structure_only=structure_only, generator=generator)
            targets = None if structure_only else _loop_targets(clip, self.device)
            terms = total_loss(outputs, targets, loop_weight=w_loop,
                               flow_weight=cfg.loss.flow_weight, pose_weight=cfg.loss.pose_weight,
                               delta=cfg.loss.loop_delta, loop_iterations=cfg.loss.loop_iterations)
            # the backward always runs, so every rank takes part in DDP's gradient reduction;
            # not pre-scaled by 1/accumulation: the update operator's gradient clip (±0.01
            # on its activations' gradients, DPVO's) is not linear in the loss scale, so
            # each clip's gradient must be the one DPVO computes for that clip alone
            if term_grads is None:
                terms.total.backward()
            else:  # the same backward, keeping the graph and the clip's factors for the split
                with record_gradient_clip():
                    terms.total.backward(retain_graph=True)
                term_grads.add({"flow": terms.flow_weight * terms.flow, "pose": terms.pose_weight * terms.pose,
                                "loop": terms.loop_weight * terms.loop})
        return terms

    def _mean_and_clip_gradients(self, clips: int) -> float:
        """Sum over this rank's clips -> mean (DDP already averaged over ranks), then clip; the norm."""
        params = [p for p in self.module.parameters() if p.grad is not None]
        if clips > 1:
            for p in params:
                p.grad.div_(clips)
        if self.cfg.optimizer.grad_clip is not None:
            return float(torch.nn.utils.clip_grad_norm_(params, self.cfg.optimizer.grad_clip))
        return float(torch.linalg.vector_norm(torch.stack([p.grad.norm() for p in params])))

    # ------------------------------------------------------------------ state
    def training_state(self, data_fingerprint: str) -> dict[str, Any]:
        """Everything besides the weights that an exact resume needs (plain containers)."""
        return {
            "step": self.step,
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            **self.curriculum.state_dict(),  # "controller", "w_loop"
            "skipped_total": self.skipped_total,
            "structure_only_steps": self.structure_only_steps,
            "clips_per_step": self.clips_per_step,
            "world_size": self.world.world_size,
            "rng": capture_rng(),
            # the clip stream is positional (seeded from (seed, clip index)); the last
            # sampler generator is kept for inspection, the index is what resumes it
            "sampler": {"seed": self.cfg.seed, "next_clip": self.step * self.clips_per_step,
                        "last_generator": self.last_generators.get("sample", torch.Generator().get_state())},
            "data_fingerprint": data_fingerprint,
        }

    def load_training_state(self, state_dict: Mapping[str, torch.Tensor], training: Mapping[str, Any],
                            reschedule: bool = False) -> None:
        """Restore weights and :meth:`training_state` (the inverse of a checkpoint).

        Args:
            reschedule: the config changed (a forced resume): keep the optimiser's moments but
                take learning rate, weight decay and schedule from the current config, the
                schedule advanced to the resumed step.
        """
        import warnings

        from autoloop.model.checkpoint import load_state_dict_checked

        load_state_dict_checked(self.module, state_dict, strict=True, source="checkpoint")
        self.optimizer.load_state_dict(training["optimizer"])
        if reschedule:
            for group in self.optimizer.param_groups:
                group["weight_decay"] = self.cfg.optimizer.weight_decay
            self.scheduler = self._make_scheduler()
            with warnings.catch_warnings():  # stepping the schedule alone, on purpose
                warnings.simplefilter("ignore", UserWarning)
                for _ in range(min(int(training["step"]), self.cfg.steps)):
                    self.scheduler.step()
        else:
            self.scheduler.load_state_dict(training["scheduler"])
        self.curriculum.load_state_dict(training)
        self.skipped_total = int(training["skipped_total"])
        self.structure_only_steps = int(training["structure_only_steps"])
        self.step = int(training["step"])
        restore_rng(training["rng"])

    def weights(self) -> dict[str, torch.Tensor]:
        """The current plain DPVO state dict (CPU copies)."""
        return model_state_dict(self.module)

    def config_dict(self) -> dict[str, Any]:
        return to_dict(self.cfg)
