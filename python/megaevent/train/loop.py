"""The training run: streams -> P x K batches -> per-stream loss -> one AdamW step, with run control.

A step draws, for every stream, this rank's share of P places x K images; forwards it (autocast
on CUDA with ``run.amp``); computes the stream's multi-similarity loss in float32 on the whole
global batch (the descriptors of the other ranks are gathered, this rank's keep their graph,
and the loss is scaled by the world size so DDP's gradient average gives exactly the gradient
of one process on the whole batch); and backpropagates it, so gradients accumulate stream by
stream. Then one clip, one AdamW step and one scheduler step.

Run control: ``latest.pt`` every ``run.save_every`` steps, every ``run.save_minutes`` and on
SIGTERM / SIGINT (then :class:`TrainInterrupted`); ``step-NNNNNN.pt`` at ``run.milestones``;
``best.pt`` when the mean validation R@1 improves; ``metrics.jsonl`` (one ``step, metric,
value`` object a line); TensorBoard under ``tb/`` when installed; ``config.yaml``, the
resolved config (dataset statistics included); ``model/``, the final model as
``MegaEvent.save`` writes it. ``resume="auto"`` continues ``latest.pt`` exactly: every draw is a
function of the seed and the step, the step's dropout is seeded by the step, and the model,
optimiser, scheduler, scaler and RNG states come back. A non-finite loss stops the run naming
the step and stream; the last checkpoint written stays the good one.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import math
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, Dict, Iterator, List, Optional, Sequence, Tuple, Union

import numpy as np
import torch
import torch.distributed as dist
from torch import Tensor

from ..model import MegaEvent
from ..model.checkpoints import check_and_load, map_checkpoint, read_checkpoint
from .._atomic import write_atomic
from . import checkpoint as ckpt_io
from .augment import Augment, dataset_stats
from .batches import Batch, StepBatches, loader
from .config import ConfigError, PairConfig, StreamConfig, TrainConfig, check, load_config
from .loss import MultiSimilarity
from .optim import build_optimizer, build_scheduler, set_trainable
from .sampler import PKSampler, derive
from .streams import LoadError, Stream, open_stream

log = logging.getLogger("megaevent.train")
PathLike = Union[str, Path]
StreamsLike = Sequence[Union[PathLike, StreamConfig, Dict[str, Any]]]
PairLike = Union[PairConfig, Dict[str, Any], Tuple[PathLike, PathLike]]
METRICS, CONFIG, STATS, MODEL_DIR = "metrics.jsonl", "config.yaml", "stats.json", "model"


class TrainError(RuntimeError):
    """A run that cannot start or continue (bad streams, a non-finite loss, an occupied folder)."""


class TrainInterrupted(KeyboardInterrupt):
    """SIGTERM / SIGINT: ``latest.pt`` was written at ``step``; rerun with ``resume="auto"``."""

    def __init__(self, step: int, checkpoint: Path) -> None:
        super().__init__(f"stopped after step {step}; {checkpoint} written, resume with --resume auto")
        self.step, self.checkpoint = step, checkpoint


# ---------------------------------------------------------------------------- config resolution


def _stream_config(s: Union[PathLike, StreamConfig, Dict[str, Any]]) -> Dict[str, Any]:
    if isinstance(s, StreamConfig):
        return dataclasses.asdict(s)
    if isinstance(s, dict):
        return dict(s)
    return {"kind": "generic", "path": str(s)}


def _pair_config(p: PairLike) -> Dict[str, Any]:
    if isinstance(p, PairConfig):
        return dataclasses.asdict(p)
    if isinstance(p, dict):
        return dict(p)
    ref, query = p
    return {"reference": str(ref), "query": str(query)}


def resolve(config: Union[None, str, PathLike, TrainConfig, Dict[str, Any]], *, streams: Optional[StreamsLike] = None,
            steps: Optional[int] = None, seed: Optional[int] = None, device: Optional[str] = None,
            validate: Union[None, PairLike, Sequence[PairLike]] = None, overrides: Sequence[str] = ()) -> TrainConfig:
    """The run's config: ``config`` (a preset name, a YAML path, a mapping or a TrainConfig), then
    the keyword arguments (``streams`` replace the config's), then ``overrides`` (``key=value``)."""
    from .presets import PRESETS

    if isinstance(config, str) and config in PRESETS:
        cfg = load_config(preset_name=config)
    else:
        cfg = load_config(config)
    data = cfg.to_dict()
    if streams is not None:
        data["data"]["streams"] = [_stream_config(s) for s in streams]
    if steps is not None:
        data["optim"]["steps"] = steps
    if seed is not None:
        data["run"]["seed"] = seed
    if device is not None:
        data["run"]["device"] = device
    if validate is not None:
        pairs = [validate] if isinstance(validate, (PairConfig, dict)) or (
            isinstance(validate, tuple) and len(validate) == 2 and not isinstance(validate[0], (tuple, dict, PairConfig))) else validate
        data["validate"]["pairs"] = [_pair_config(p) for p in pairs]
    return load_config(data, overrides=overrides)


# ---------------------------------------------------------------------------- small pieces


def _device(name: str, local_rank: int) -> torch.device:
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ConfigError(f"run.device: {name} asked, but CUDA is not available here")
        if name == "cuda":
            name = f"cuda:{local_rank}"
    return torch.device(name)


def _init_distributed(device: str) -> Tuple[int, int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        use_cuda = device.startswith("cuda") or (device == "auto" and torch.cuda.is_available())
        dist.init_process_group("nccl" if use_cuda else "gloo")
    if dist.is_initialized():
        return dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0"))
    return 0, 1, 0


def _load_parts(net: MegaEvent, path: str, parts: Tuple[str, ...], key: str) -> None:
    """Load only ``parts`` (``backbone``; ``aggregator`` + ``proj``) of any known checkpoint."""
    if not Path(path).exists():
        raise ConfigError(f"{key}: {path} does not exist")
    mapped = map_checkpoint(read_checkpoint(path))
    keep = {k: v for k, v in mapped.state.items() if k.split(".", 1)[0] in parts}
    if not keep:
        raise ConfigError(f"{key}: {path} holds no {' / '.join(parts)} weights (layout {mapped.layout!r})")
    check_and_load(net, dataclasses.replace(mapped, state=keep, parts=parts), path, True, net.describe())


def build_model(cfg: TrainConfig, mean: Sequence[float], std: Sequence[float]) -> MegaEvent:
    """The network of ``cfg.model``, initialised from the seed and ``cfg.init``."""
    m = cfg.model
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(derive(cfg.run.seed, "init"))
        net = MegaEvent(m.vit, salad=m.salad, descriptor_dim=m.descriptor_dim, image_size=m.image_size,
                        mean=mean, std=std, representation=m.representation)
    if cfg.init.model:
        if not Path(cfg.init.model).exists():
            raise ConfigError(f"init.model: {cfg.init.model} does not exist")
        net.load_checkpoint(cfg.init.model)
        net.mean, net.std = tuple(mean), tuple(std)
    if cfg.init.encoder:
        _load_parts(net, cfg.init.encoder, ("backbone",), "init.encoder")
    if cfg.init.head:
        _load_parts(net, cfg.init.head, ("aggregator", "proj"), "init.head")
    return net


class Metrics:
    """``metrics.jsonl`` (and TensorBoard when installed); on resume, records past the step are dropped."""

    def __init__(self, out: Path, start: int, tensorboard: bool) -> None:
        self.path = out / METRICS
        if self.path.exists():
            kept = [line for line in self.path.read_text().splitlines() if line.strip() and _step_of(line) <= start]
            write_atomic(self.path, ("\n".join(kept) + "\n" if kept else "").encode())
        self.fh = self.path.open("a")
        self.tb = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter

                self.tb = SummaryWriter(str(out / "tb"), purge_step=start + 1 if start else None)
            except ImportError:
                pass

    def log(self, step: int, values: Dict[str, float]) -> None:
        for k, v in values.items():
            self.fh.write(json.dumps({"step": step, "metric": k, "value": v}) + "\n")
            if self.tb is not None:
                self.tb.add_scalar(k, v, step)
        self.fh.flush()

    def close(self) -> None:
        self.fh.close()
        if self.tb is not None:
            self.tb.close()


def _step_of(line: str) -> int:
    try:
        return int(json.loads(line)["step"])
    except (ValueError, KeyError, TypeError):
        return -1


class Validator:
    """Mean R@1 (scorable) over reference / query pairs, through ``megaevent.eval``."""

    def __init__(self, pairs: Sequence[PairConfig], seed: int, batch_size: int) -> None:
        from ..eval import open_set

        self.batch_size = batch_size
        self.pairs = []
        for i, p in enumerate(pairs):
            name = p.name or f"{Path(p.query).name}-vs-{Path(p.reference).name}"
            kw = dict(i2e=p.i2e, variant=p.variant, seed=seed)
            try:
                self.pairs.append((name, open_set(p.reference, name="reference", **kw), open_set(p.query, name="query", **kw),
                                   p.radius_m))
            except ValueError as exc:
                raise ConfigError(f"validate.pairs.{i}: {exc}") from None

    def describe(self, net: MegaEvent, frames: Any, device: torch.device) -> np.ndarray:
        from ..eval import describe_frames

        out = []
        for s in range(0, len(frames), self.batch_size):
            rows = list(range(s, min(s + self.batch_size, len(frames))))
            out.append(describe_frames(net, frames.load(rows), device=device, batch_size=self.batch_size))
        return np.concatenate(out)

    def __call__(self, net: MegaEvent, device: torch.device) -> Dict[str, float]:
        from ..eval.evaluate import score_pair

        was = net.training
        net.eval()
        scores = {}
        try:
            for name, ref, query, radius in self.pairs:
                res = score_pair(name, ref, query, self.describe(net, ref, device), self.describe(net, query, device),
                                 radius_m=radius)
                scores[f"val/{name}/R@1"] = float(res.summary["recall"]["scorable"]["R@1"] or 0.0)
        finally:
            net.train(was)
        scores["val/R@1"] = float(np.mean(list(scores.values())))
        return scores


@contextlib.contextmanager
def _stop_signals() -> Iterator[Dict[str, Optional[int]]]:
    """SIGTERM / SIGINT set a flag the loop checks after each step (main thread only)."""
    flag: Dict[str, Optional[int]] = {"signal": None}
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return

    def handler(signum: int, _frame: Any) -> None:
        if flag["signal"] is not None:  # a second signal: stop now
            raise KeyboardInterrupt
        flag["signal"] = signum

    previous = {s: signal.signal(s, handler) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield flag
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def _progress(enabled: bool, total: int, initial: int) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc="train", unit="step", file=sys.stderr, dynamic_ncols=True)


# ---------------------------------------------------------------------------- the run


class Trainer:
    """One run in ``out``; :func:`train` is the way in."""

    def __init__(self, cfg: TrainConfig, out: Path, *, resume: Optional[PathLike], progress: bool) -> None:
        self.out, self.progress = out, progress
        self.rank, self.world, local_rank = _init_distributed(cfg.run.device)
        self.device = _device(cfg.run.device, local_rank)
        if self.device.type == "cuda":
            torch.cuda.set_device(self.device)
        self.cuda = self.device.type == "cuda"
        self.ckpt = self._find_resume(cfg, resume)
        if self.ckpt is not None:
            ckpt_io.check_architecture(self.ckpt, cfg.to_dict())
            changed = _changed(self.ckpt["config"], cfg.to_dict())
            if changed:
                log.warning("resuming %s with changed settings: %s", self.ckpt["path"], ", ".join(changed))
        self.cfg = cfg
        self.seed = cfg.run.seed
        self.streams, self.samplers = self._open_streams()
        mean, std = self._statistics()
        self.cfg = cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, mean=tuple(mean), std=tuple(std)))
        self.net = build_model(cfg, mean, std).to(self.device)
        self.counts = set_trainable(self.net, cfg.trainable)
        if self.cuda and cfg.run.grad_checkpointing:
            self.net.backbone.set_grad_checkpointing(True)
        self.optimizer = build_optimizer(self.net, cfg.optim)
        self.scheduler = build_scheduler(self.optimizer, cfg.optim)
        self.amp = self.cuda and cfg.run.amp
        self.amp_dtype = torch.float16 if cfg.run.amp_dtype == "float16" else torch.bfloat16
        self.scaler = torch.amp.GradScaler(self.device.type, enabled=self.amp and self.amp_dtype == torch.float16)
        self.loss = MultiSimilarity(cfg.loss)
        self.augment = Augment(cfg.augment, cfg.data.image_size, mean, std, derive(self.seed, "augment"))
        self.step, self.best, self.history, self.replaced = 0, {"score": None, "step": None}, [], 0
        if self.ckpt is not None:
            self._restore(self.ckpt)
        self.ddp = None
        if self.world > 1:
            self.ddp = torch.nn.parallel.DistributedDataParallel(
                self.net, device_ids=[self.device.index] if self.cuda else None)
        self.validator = Validator(cfg.validate.pairs, self.seed, cfg.validate.batch_size) if cfg.validate.pairs else None

    # ------------------------------------------------------------------ setup

    def _find_resume(self, cfg: TrainConfig, resume: Optional[PathLike]) -> Optional[Dict[str, Any]]:
        latest = self.out / ckpt_io.LATEST
        if resume is None:
            if latest.exists():
                raise TrainError(f"{self.out} already holds a run ({latest}); continue it with --resume auto "
                                 "(resume='auto'), or train into another folder")
            return None
        if str(resume) == "auto":
            return ckpt_io.load(latest) if latest.exists() else None
        return ckpt_io.load(resume)

    def _open_streams(self) -> Tuple[List[Stream], List[PKSampler]]:
        d = self.cfg.data
        if not d.streams:
            raise ConfigError("data.streams: no stream given (--stream DIR, or data.streams in the config)")
        streams, samplers = [], []
        for i, s in enumerate(d.streams):
            if not s.frame_size:
                s = dataclasses.replace(s, frame_size=d.image_size)
            stream = open_stream(s, i, min_images=d.images_per_place, seed=self.seed)
            sampler = PKSampler(stream, i, s.places_per_batch or d.places_per_batch, d.images_per_place, self.seed)
            if sampler.P % self.world:
                raise ConfigError(f"data.places_per_batch: P = {sampler.P} of stream {stream.name} does not split over "
                                  f"{self.world} ranks")
            if self.rank == 0:
                log.info("stream %d %s", i, stream.describe())
            streams.append(stream)
            samplers.append(sampler)
        return streams, samplers

    def _statistics(self) -> Tuple[Tuple[float, ...], Tuple[float, ...]]:
        if self.ckpt is not None:
            return tuple(self.ckpt["mean"]), tuple(self.ckpt["std"])
        d = self.cfg.data
        if d.mean is not None and d.std is not None:
            return tuple(d.mean), tuple(d.std)
        cache = self.out / STATS
        if self.rank == 0:
            self.out.mkdir(parents=True, exist_ok=True)
            stats = dataset_stats(self.streams, d.stats_images, d.image_size, derive(self.seed, "i2e"), cache)
        if self.world > 1:
            dist.barrier()
        if self.rank != 0:
            stats = dataset_stats(self.streams, d.stats_images, d.image_size, derive(self.seed, "i2e"), cache)
        log.info("dataset mean %s, std %s", [round(v, 4) for v in stats[0]], [round(v, 4) for v in stats[1]])
        return stats

    def _restore(self, ckpt: Dict[str, Any]) -> None:
        self.net.load_state_dict(ckpt["model"])
        try:
            self.optimizer.load_state_dict(ckpt["optimizer"])
        except ValueError as exc:
            raise ckpt_io.CheckpointError(f"{ckpt['path']}: the optimiser state does not fit this run's trainable "
                                          f"parameters (trainable.*): {exc}") from None
        self.scheduler.load_state_dict(ckpt["scheduler"])  # keeps this run's schedule function
        self.scaler.load_state_dict(ckpt["scaler"])
        self.step, self.best, self.history = int(ckpt["step"]), dict(ckpt["best"]), list(ckpt["history"])
        self.replaced = int(ckpt.get("data", {}).get("replaced", 0))
        ckpt_io.set_rng_state(ckpt["rng"])
        log.info("resumed %s at step %d", ckpt["path"], self.step)

    # ------------------------------------------------------------------ state

    def state(self) -> Dict[str, Any]:
        return {"step": self.step, "model": self.net.state_dict(), "model_config": self.net.config(),
                "optimizer": self.optimizer.state_dict(), "scheduler": self.scheduler.state_dict(),
                "scaler": self.scaler.state_dict(), "config": self.cfg.to_dict(), "mean": list(self.net.mean),
                "std": list(self.net.std), "best": dict(self.best), "history": list(self.history),
                "rng": ckpt_io.rng_state(), "data": {"replaced": self.replaced, "sampler_step": self.step},
                "world_size": self.world}

    def save(self, *names: str) -> Path:
        state = self.state()
        paths = [ckpt_io.save(self.out / n, state) for n in names]
        return paths[0]

    # ------------------------------------------------------------------ one step

    def forward_loss(self, batch: Batch) -> Tuple[Tensor, int]:
        model = self.ddp or self.net
        x = batch.images.to(self.device, non_blocking=True)
        labels = batch.labels.to(self.device)
        with torch.autocast(self.device.type, dtype=self.amp_dtype, enabled=self.amp):
            desc = model(x)
        desc = desc.float()
        if self.world > 1:
            parts = [torch.empty_like(desc) for _ in range(self.world)]
            dist.all_gather(parts, desc.detach().contiguous())
            parts[self.rank] = desc
            desc = torch.cat(parts)
            lab = [torch.empty_like(labels) for _ in range(self.world)]
            dist.all_gather(lab, labels)
            labels = torch.cat(lab)
        return self.loss(desc, labels)

    def train_step(self, batches: Sequence[Batch]) -> Dict[str, float]:
        torch.manual_seed(derive(self.seed, "step", self.step, self.rank))
        self.net.train()
        values: Dict[str, float] = {}
        total = 0.0
        for i, batch in enumerate(batches):
            sync = self.ddp is None or i == len(batches) - 1
            with (contextlib.nullcontext() if sync else self.ddp.no_sync()):
                loss, pairs = self.forward_loss(batch)
                value = float(loss.detach())
                name = self.streams[batch.stream].name
                if not math.isfinite(value):
                    raise TrainError(f"the loss of stream {name} is {value} at step {self.step + 1}; stopped, the last "
                                     f"checkpoint written ({self.out / ckpt_io.LATEST}) is kept")
                self.scaler.scale(loss * self.world).backward()
            values[f"loss/{name}"] = value
            values[f"pairs/{name}"] = float(pairs)
            total += value
        self.scaler.unscale_(self.optimizer)
        params = [p for g in self.optimizer.param_groups for p in g["params"]]
        clip = self.cfg.optim.clip if self.cfg.optim.clip > 0 else float("inf")
        norm = float(torch.nn.utils.clip_grad_norm_(params, clip))
        if not math.isfinite(norm) and not self.scaler.is_enabled():
            raise TrainError(f"the gradient norm is {norm} at step {self.step + 1}; stopped, the last checkpoint "
                             f"written ({self.out / ckpt_io.LATEST}) is kept")
        lrs = {f"lr/{g['name']}": g["lr"] for g in self.optimizer.param_groups}
        self.scaler.step(self.optimizer)
        self.scaler.update()
        self.scheduler.step()
        self.optimizer.zero_grad(set_to_none=True)
        self.step += 1
        return {"loss": total, **values, "grad_norm": norm, "lr": lrs.get("lr/head", next(iter(lrs.values()))), **lrs}

    # ------------------------------------------------------------------ validation

    def validate(self, metrics: Optional[Metrics]) -> None:
        if self.validator is None:
            return
        if self.rank == 0:
            scores = self.validator(self.net, self.device)
            self.history.append({"step": self.step, **scores})
            if metrics is not None:
                metrics.log(self.step, scores)
            score = scores["val/R@1"]
            log.info("step %d: validation R@1 %.4f", self.step, score)
            if self.best["score"] is None or score > self.best["score"]:
                self.best = {"score": score, "step": self.step}
                self.save(ckpt_io.BEST)
        if self.world > 1:
            dist.barrier()

    # ------------------------------------------------------------------ the loop

    def run(self, stop_at: Optional[int] = None) -> Path:
        cfg, out = self.cfg, self.out
        total = cfg.optim.steps
        stop = min(total, stop_at) if stop_at is not None else total
        metrics = None
        if self.rank == 0:
            out.mkdir(parents=True, exist_ok=True)
            write_atomic(out / CONFIG, cfg.to_yaml().encode())
            metrics = Metrics(out, self.step, cfg.run.tensorboard)
            log.info("%s; %d trainable, %d frozen parameters; %s on %s, %d rank(s)", self.net.describe(),
                     self.counts["trainable"], self.counts["frozen"], "AMP" if self.amp else "fp32", self.device, self.world)
        try:
            if self.step == 0 and cfg.validate.at_start:
                self.validate(metrics)
            if self.step == 0 and self.rank == 0 and not (out / ckpt_io.LATEST).exists():
                self.save(ckpt_io.LATEST)
            self._loop(stop, metrics)
            if self.step >= total and self.validator is not None and (not self.history or self.history[-1]["step"] != self.step):
                self.validate(metrics)
            if self.rank == 0:
                path = self.save(ckpt_io.LATEST)
                if self.step >= total:
                    self.net.save(out / MODEL_DIR)
                return path
            return out / ckpt_io.LATEST
        finally:
            if metrics is not None:
                metrics.close()
            if self.world > 1 and dist.is_initialized():
                dist.barrier()

    def _loop(self, stop: int, metrics: Optional[Metrics]) -> None:
        cfg = self.cfg
        if self.step >= stop:
            return
        data = StepBatches(self.streams, self.samplers, self.augment, self.step, stop, self.rank, self.world,
                           derive(self.seed, "i2e"), cfg.data.max_tries)
        bar = _progress(self.progress and self.rank == 0, cfg.optim.steps, self.step)
        last_save, pending, n_streams = time.monotonic(), [], len(self.streams)
        tick, images = time.perf_counter(), 0
        try:
            with _stop_signals() as flag:
                for batch in loader(data, cfg.data.workers):
                    for r in batch.replaced:
                        log.warning("stream %s: unreadable image replaced: %s", self.streams[batch.stream].name, r)
                    self.replaced += len(batch.replaced)
                    pending.append(batch)
                    if len(pending) < n_streams:
                        continue
                    values = self.train_step(pending)
                    images += sum(len(b.labels) for b in pending) * self.world
                    pending = []
                    now = time.perf_counter()
                    rate = images / max(now - tick, 1e-9)
                    values["images_per_s"], values["data/replaced"] = rate, float(self.replaced)
                    if bar is not None:
                        bar.set_postfix(loss=f"{values['loss']:.4f}", lr=f"{values['lr']:.2e}", img_s=f"{rate:.0f}",
                                        refresh=False)
                        bar.update(1)
                    if metrics is not None and (self.step % cfg.run.log_every == 0 or self.step == stop):
                        metrics.log(self.step, values)
                    if self.step % cfg.validate.every == 0 and self.step < cfg.optim.steps:
                        self.validate(metrics)
                    stopping = self._stop_requested(flag)
                    due = (self.step % cfg.run.save_every == 0 or stopping or
                           time.monotonic() - last_save >= cfg.run.save_minutes * 60)
                    if self.rank == 0:
                        if self.step in cfg.run.milestones:
                            self.save(ckpt_io.milestone_name(self.step))
                        if due and (self.step < stop or stopping):
                            self.save(ckpt_io.LATEST)
                            last_save = time.monotonic()
                    if stopping:
                        if self.world > 1:
                            dist.barrier()
                        raise TrainInterrupted(self.step, self.out / ckpt_io.LATEST)
        except LoadError as exc:
            raise TrainError(str(exc)) from None
        finally:
            if bar is not None:
                bar.close()

    def _stop_requested(self, flag: Dict[str, Optional[int]]) -> bool:
        stop = flag["signal"] is not None
        if self.world > 1:
            t = torch.tensor([1.0 if stop else 0.0], device=self.device if self.cuda else "cpu")
            dist.all_reduce(t)
            stop = bool(t.item() > 0)
        return stop


def _changed(old: Dict[str, Any], new: Dict[str, Any], prefix: str = "") -> List[str]:
    out = []
    for k in sorted(old.keys() | new.keys()):
        a, b = old.get(k), new.get(k)
        key = f"{prefix}{k}"
        if isinstance(a, dict) and isinstance(b, dict):
            out += _changed(a, b, key + ".")
        elif a != b and key not in ("data.mean", "data.std"):
            out.append(f"{key}: {a!r} -> {b!r}")
    return out


def train(config: Union[None, str, PathLike, TrainConfig, Dict[str, Any]], out: PathLike, *,
          streams: Optional[StreamsLike] = None, steps: Optional[int] = None, seed: Optional[int] = None,
          device: Optional[str] = None, progress: bool = True, validate: Union[None, PairLike, Sequence[PairLike]] = None,
          resume: Optional[PathLike] = None, stop_at: Optional[int] = None, overrides: Sequence[str] = ()) -> Path:
    """Train into ``out``; returns the path of the last checkpoint written (``out/latest.pt``).

    ``config``: a preset name (``"tiny"``, ``"vits14"``, ``"vitb14"``), a YAML file, a mapping, a
    :class:`TrainConfig`, or None (resuming: the checkpoint's own config); ``streams``: folders (generic streams) or stream configs, replacing the
    config's; ``steps``: the schedule's length (``optim.steps``; 0 writes the untrained model);
    ``validate``: a ``(reference, query)`` pair or a list of them; ``resume``: ``"auto"``
    (``out/latest.pt`` when present) or a checkpoint path; ``stop_at``: stop after that many steps
    (the schedule still spans ``steps``), as a job with a time limit does. Under ``torchrun`` every
    rank calls this and rank 0 writes. The final model also goes to ``out/model`` (``MegaEvent.save``).
    """
    out = Path(out)
    if config is None and resume is not None:
        path = out / ckpt_io.LATEST if str(resume) == "auto" else Path(resume)
        if path.exists():
            config = ckpt_io.load(path)["config"]
    cfg = resolve(config, streams=streams, steps=steps, seed=seed, device=device, validate=validate, overrides=overrides)
    trainer = Trainer(check(cfg), out, resume=resume, progress=progress)
    return trainer.run(stop_at)


__all__ = ["TrainError", "TrainInterrupted", "Trainer", "build_model", "resolve", "train"]
