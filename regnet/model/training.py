"""Training REGNet on generator data: :class:`TrainConfig` and :func:`train` (``python -m regnet.train``).


All three stages jointly (L1 + L2 + L3), Adam at 1e-3 halved every 5 epochs
(the paper; or ``--lr-schedule cosine``: per-step warm-up and cosine decay),
the authors' colour augmentation, tqdm progress, a metrics log
(``metrics.jsonl``), a loss-curve PNG, a checkpoint every epoch
(``epoch_XXX.pt`` and ``last.pt``, written atomically) and ``--resume`` that
continues a killed run exactly: model, optimiser, data order and every random
state are restored and the learning rate is a pure function of the step, so a
resumed run gives the same result as an uninterrupted one.

The command line is :class:`TrainConfig` (one flag per field), stored in every
checkpoint (``meta["train_config"]``); ``--resume`` refuses a changed setting
by name, except those of :data:`RESUMABLE`. Every setting, every view file and
the output folder are checked before the first step: bad input ends with exit
2 and one line on stderr (``--verbose``: and the traceback).

Multi-process training uses torch's distributed engine:
``torchrun --nproc-per-node 2 -m regnet.train ...`` (DDP; gloo on CPU, nccl
where GPUs exist); each process reads its own shard of every epoch.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, NamedTuple

from ..core.atomic import write_text_atomic
from ..core.defaults import PRECISIONS
from ..core.inputs import CheckpointError, InputError, check_checkpoint_file, check_folder
from ..io.views import HOLD_TARGETS
from .config import VARIANTS, ModelConfig
from .precision import torch_device

# numpy, torch and the network are imported in the functions that use them: the command line and its
# TrainConfig checks (every flag's range, --init's file) answer without them.


LOSS_KEYS = ("total", "score", "grn", "refine", "grn_cls", "grn_center", "grn_r", "grn_theta", "grn_score")


def split_files(files: list[str], val_fraction: float, seed: int) -> tuple[list[str], list[str]]:
    """A fixed split by scene (all views of a scene on one side)."""
    import numpy as np

    scenes = sorted({os.path.basename(f).split("_view_")[0] for f in files})
    rng = np.random.default_rng(seed)
    val = set(rng.choice(scenes, size=int(round(val_fraction * len(scenes))), replace=False).tolist()) if val_fraction > 0 else set()
    tr = [f for f in files if os.path.basename(f).split("_view_")[0] not in val]
    va = [f for f in files if os.path.basename(f).split("_view_")[0] in val]
    return tr, va


LR_SCHEDULES = ("step", "cosine")

MAX_COUNT = 100_000
"""Upper bound of ``--epochs``."""
MAX_STEPS = 100_000_000
"""Upper bound of ``--max-steps``, ``--save-every`` and ``--warmup-steps``."""
MAX_BATCH = 4096
"""Upper bound of ``--batch-size``."""
MAX_WORKERS = 256
"""Upper bound of ``--workers``."""
MAX_POINTS = 1_000_000
"""Upper bound of ``--points`` and ``--refine-samples``."""

RESUMABLE = ("epochs", "max_steps", "save_every", "workers", "device", "quiet", "resume", "out")
"""TrainConfig fields that may differ when a run is resumed: a longer ``--epochs`` or another
``--max-steps`` cap (both only with ``--lr-schedule step``: the cosine schedule is fixed by the run's total
steps), ``--save-every``, ``--workers`` (the same batches either way), ``--device`` and ``--quiet``.
``--init`` may be left out (the weights come from last.pt). Every other change is refused."""


def _flag(default: Any, help: str, **argparse_kw: Any) -> Any:
    """A :class:`TrainConfig` field: its default, its ``--help`` text and further argparse settings."""
    return field(default=default, metadata={"help": help, **argparse_kw})


@dataclass(frozen=True)
class TrainConfig:
    """One training run: the command line of ``python -m regnet.train`` (a flag per field, ``--batch-size``
    for ``batch_size``; :func:`regnet.train.build_parser` derives it) and the record kept in every checkpoint's meta
    (``meta["train_config"]``, :meth:`to_dict`). Invalid values raise :class:`InputError` naming the flag."""

    data: tuple[str, ...] = _flag((), "generator output folder(s); several are trained on together (same gripper)",
                                  nargs="+", metavar="DIR", required=True)
    hold_labels: tuple[str, ...] = _flag((), "physical labels (python -m datagen.hold_labels --method analytic), one "
                                         "folder per --data folder in its order: the ground truth is then the grasps "
                                         "that carry their object's weight, scored by the friction left over "
                                         "(regnet.io.views.hold_targets)", nargs="+", metavar="DIR")
    hold_target: str = _flag("set", "what --hold-labels change: 'set' (the ground truth G is the grasps that hold, "
                                    "scored by the friction left over) or 'score' (G stays every labelled grasp, so "
                                    "the RN's y stays the geometric label, collision-free and near a labelled grasp; "
                                    "only the scores become the hold score, 0 for a grasp that slips)",
                             choices=HOLD_TARGETS)
    out: str = _flag("", "run folder (checkpoints, metrics.jsonl, loss.png)", required=True)
    preset: str = _flag("small", "model size (ModelConfig.preset)", choices=("small", "paper"))
    variant: str = _flag("w_rn", "Table III variant", choices=VARIANTS)
    points: int | None = _flag(None, "override the preset's input size N (at least its first set-abstraction "
                                     "level's centroids: 2048 for small, 5120 for paper; at most 1,000,000)")
    assignment: str = _flag("min_loss", "ground truth of each centre (ModelConfig.target_assignment; 'nearest' = "
                                        "the paper's)", choices=("min_loss", "nearest"))
    crop_margin: float | None = _flag(None, "grow the RN's crop past the closing area by M metres, in [0, 0.1] "
                                            "(ModelConfig.refine_crop_margin)", metavar="M")
    refine_samples: int | None = _flag(None, "override the preset's RN points per proposal (1 to 1,000,000)")
    epochs: int = _flag(20, "passes over the training views (1 to 100,000)")
    batch_size: int = _flag(4, "views per step (1 to 4096)")
    lr: float = _flag(1e-3, "Adam's learning rate (finite, > 0)")
    lr_schedule: str = _flag("step", "'step': halved every 5 epochs (the paper); 'cosine': linear warm-up over "
                                     "--warmup-steps, then cosine decay to --lr-floor x --lr at the run's last step",
                             choices=LR_SCHEDULES)
    warmup_steps: int = _flag(50, "steps of linear warm-up of the cosine schedule (0 to 1e8)")
    lr_floor: float = _flag(0.01, "the cosine schedule's last learning rate, as a fraction of --lr, in [0, 1]")
    seed: int = _flag(0, "seed of the initial weights, the split, the data order and every sample (0 <= seed < 2^31)")
    val_fraction: float = _flag(0.0, "share of the scenes held out of training, in [0, 1) (counted in the meta)")
    max_steps: int = _flag(0, "cap the steps per epoch (0 = all, at most 1e8; for smoke tests)")
    no_augment: bool = _flag(False, "no colour augmentation")
    resume: bool = _flag(False, "continue the run in --out from its last.pt, with the same settings (except "
                                "those of regnet.model.training.RESUMABLE)")
    init: str | None = _flag(None, "start from the weights of this checkpoint (fine-tuning; a fresh optimiser)")
    save_every: int = _flag(0, "also save the weights every STEPS steps of an epoch (epoch_XXX_step_YYYYY.pt)",
                            metavar="STEPS")
    device: str = _flag("cpu", "where the model, batches and targets live", choices=("cpu", "cuda"))
    precision: str = _flag("auto", "the forward pass's precision: auto (bf16 autocast only where the device runs bf16 "
                                   "natively, else fp32; regnet.model.precision), fp32 or bf16 (weights, gradients and "
                                   "losses stay fp32); the choice and why are in every checkpoint's meta",
                           choices=PRECISIONS)
    workers: int = _flag(0, "DataLoader processes loading the next batches while the model computes "
                            "(0 = in this process, at most 256; the same batches either way)")
    quiet: bool = _flag(False, "no progress bar, no per-epoch lines")

    def __post_init__(self) -> None:
        object.__setattr__(self, "data", tuple(str(d) for d in self.data))
        object.__setattr__(self, "hold_labels", tuple(str(d) for d in self.hold_labels))
        problems = [
            (bool(self.data), "data", "give at least one generator output folder"),
            (bool(self.out), "out", "give the run folder"),
            (not self.hold_labels or len(self.hold_labels) == len(self.data), "hold_labels",
             f"give one labels folder per --data folder ({len(self.data)}), got {len(self.hold_labels)}"),
            (self.hold_target in HOLD_TARGETS, "hold_target", f"must be one of {', '.join(HOLD_TARGETS)}"),
            (self.hold_target == "set" or bool(self.hold_labels), "hold_target",
             "'score' takes the scores from physical labels: give --hold-labels"),
            (self.preset in ("small", "paper"), "preset", "must be small or paper"),
            (self.variant in VARIANTS, "variant", f"must be one of {', '.join(VARIANTS)}"),
            (self.assignment in ("min_loss", "nearest"), "assignment", "must be min_loss or nearest"),
            (self.lr_schedule in LR_SCHEDULES, "lr_schedule", f"must be one of {', '.join(LR_SCHEDULES)}"),
            (self.device in ("cpu", "cuda"), "device", "must be cpu or cuda"),
            (self.precision in PRECISIONS, "precision", f"must be one of {', '.join(PRECISIONS)}"),
            (1 <= self.epochs <= MAX_COUNT, "epochs", f"must be from 1 to {MAX_COUNT:,}"),
            (1 <= self.batch_size <= MAX_BATCH, "batch_size", f"must be from 1 to {MAX_BATCH:,}"),
            (math.isfinite(self.lr) and self.lr > 0, "lr", "must be a finite number > 0"),
            (0 <= self.warmup_steps <= MAX_STEPS, "warmup_steps", f"must be from 0 to {MAX_STEPS:,}"),
            (math.isfinite(self.lr_floor) and 0 <= self.lr_floor <= 1, "lr_floor", "must be in [0, 1]"),
            (0 <= self.seed < 2**31, "seed", "must be in [0, 2^31)"),
            (math.isfinite(self.val_fraction) and 0 <= self.val_fraction < 1, "val_fraction", "must be in [0, 1)"),
            (0 <= self.max_steps <= MAX_STEPS, "max_steps", f"must be from 0 to {MAX_STEPS:,} (0 = every step of an "
                                                             "epoch)"),
            (0 <= self.save_every <= MAX_STEPS, "save_every", f"must be from 0 to {MAX_STEPS:,} (0 = only at the end "
                                                              "of each epoch)"),
            (0 <= self.workers <= MAX_WORKERS, "workers", f"must be from 0 to {MAX_WORKERS}"),
            (self.points is None or self.points <= MAX_POINTS, "points", f"must be at most {MAX_POINTS:,}"),
            (self.crop_margin is None or (math.isfinite(self.crop_margin) and 0 <= self.crop_margin <= 0.1),
             "crop_margin", "must be in [0, 0.1] metres"),
            (self.refine_samples is None or 1 <= self.refine_samples <= MAX_POINTS, "refine_samples",
             f"must be from 1 to {MAX_POINTS:,}"),
        ]
        for ok, name, what in problems:
            if not ok:
                raise InputError(f"{flag_name(name)} {getattr(self, name)}: {what}")
        if self.points is not None:
            need = ModelConfig.preset(self.preset).sa[0].npoint
            if self.points < need:
                raise InputError(f"--points {self.points}: the {self.preset} preset needs at least {need} points "
                                 "(its first set-abstraction level samples that many centroids)")
        try:
            self.model_config()
        except ValueError as e:
            raise InputError(f"these settings make no valid model: {e}") from None

    def model_config(self) -> ModelConfig:
        """The :class:`ModelConfig` of the preset, variant and overrides."""
        overrides: dict[str, Any] = {"target_assignment": self.assignment}
        if self.points is not None:
            overrides["num_points"] = self.points
        if self.crop_margin is not None:
            overrides["refine_crop_margin"] = self.crop_margin
        if self.refine_samples is not None:
            overrides["refine_samples"] = self.refine_samples
        return ModelConfig.preset(self.preset, variant=self.variant, **overrides)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types (tuples as lists), as stored in the checkpoints."""
        return {f.name: list(v) if isinstance(v, tuple) else v for f in fields(self) for v in [getattr(self, f.name)]}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "TrainConfig":
        """Inverse of :meth:`to_dict` (keys this version does not know are ignored; an older run's
        ``bf16`` switch reads as ``precision`` bf16 or fp32)."""
        names = {f.name for f in fields(cls)}
        kw = {k: v for k, v in d.items() if k in names}
        if "bf16" in d and "precision" not in d:
            kw["precision"] = "bf16" if d["bf16"] else "fp32"
        return cls(**kw)

    def resume_conflicts(self, stored: dict[str, Any]) -> list[str]:
        """``--flag STORED (now NEW)`` for each setting of ``stored`` (the :meth:`to_dict` of the run being
        resumed; keys it lacks are not compared) that differs and may not change (:data:`RESUMABLE`)."""
        free = set(RESUMABLE) - ({"epochs", "max_steps"} if self.lr_schedule == "cosine" else set())
        mine = self.to_dict()
        mine["data"] = [os.path.abspath(d) for d in self.data]
        out = []
        for k, v in stored.items():
            if k == "data" and isinstance(v, list):
                v = [os.path.abspath(str(d)) for d in v]
            if k in mine and k not in free and mine[k] != v and not (k == "init" and mine[k] is None):
                out.append(f"{flag_name(k)} {_show(v)} (now {_show(mine[k])})")
        return out


def flag_name(field_name: str) -> str:
    """The command-line flag of a :class:`TrainConfig` field: ``--batch-size`` for ``batch_size``."""
    return "--" + field_name.replace("_", "-")


def _show(v: Any) -> str:
    return " ".join(map(str, v)) if isinstance(v, list) else str(v)


def learning_rate(cfg: TrainConfig, epoch: int, step: int, steps_per_epoch: int) -> float:
    """The learning rate of step ``step`` (0-based) of ``epoch``: ``step``: lr / 2^(epoch // 5);
    ``cosine``: lr (g + 1) / warmup for the first ``warmup_steps`` global steps g, then from lr down to
    ``lr_floor * lr`` along half a cosine, reached at the run's last step (epochs x steps_per_epoch)."""
    if cfg.lr_schedule == "step":
        return cfg.lr * 0.5 ** (epoch // 5)
    g, total = epoch * steps_per_epoch + step, cfg.epochs * steps_per_epoch
    if g < cfg.warmup_steps:
        return cfg.lr * (g + 1) / cfg.warmup_steps
    t = min(1.0, (g - cfg.warmup_steps) / max(1, total - 1 - cfg.warmup_steps))
    return cfg.lr * (cfg.lr_floor + (1 - cfg.lr_floor) * 0.5 * (1 + math.cos(math.pi * t)))


def _ddp() -> tuple[int, int]:
    import torch
    import torch.distributed as dist

    if "WORLD_SIZE" in os.environ and int(os.environ["WORLD_SIZE"]) > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    if dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def data_files(cfg: TrainConfig, progress: bool = False) -> tuple[list[str], GripperConfig]:
    """The view files of every ``--data`` folder, each checked (:func:`~regnet.io.views.check_view_file`),
    and the gripper they share; raises :class:`InputError` naming the first bad folder or file."""
    from ..geometry.gripper import GripperConfig
    from ..io.views import check_manifest, check_view_files, dataset_gripper, view_files

    files, grippers = [], []
    for root in cfg.data:
        check_folder(root, "--data")
        found = view_files(root)
        if not found:
            raise InputError(f"--data {root}: no generator view files (*_view_*.npz) in it")
        files += found
        grippers.append(dataset_gripper(root) or GripperConfig())
    if any(g != grippers[0] for g in grippers[1:]):
        raise InputError("the --data folders were generated with different grippers "
                         f"({', '.join(str(g) for g in grippers)}); train on one gripper at a time")
    check_view_files(files, progress=progress)
    for root in cfg.data:
        check_manifest(root, files)
    return files, grippers[0]


def hold_labels(cfg: TrainConfig, files: list[str]) -> dict[str, dict[int, np.ndarray]] | None:
    """``--hold-labels`` read for the ViewDataset (None without them): each folder's margins by scene, keyed by
    the real path of its ``--data`` folder; refuses labels that miss a scene of ``files`` or disagree with its
    grasps."""
    if not cfg.hold_labels:
        return None
    from ..io.views import VIEW_NAME, read_hold_labels

    out = {}
    for root, lab in zip(cfg.data, cfg.hold_labels):
        out[os.path.realpath(root)] = read_hold_labels(lab, root)
    for f in files:
        key = os.path.realpath(os.path.dirname(f))
        if key not in out:
            raise InputError(f"--hold-labels: {f} lies in a subfolder of its --data folder; physical labels "
                             "cover the view files a generator folder holds itself")
        m = VIEW_NAME.match(os.path.basename(f))
        if m is not None and int(m.group(1)) not in out[key]:
            lab = cfg.hold_labels[[os.path.realpath(r) for r in cfg.data].index(key)]
            raise InputError(f"--hold-labels {lab}: no line for scene {int(m.group(1))} of {f}: run its "
                             "python -m datagen.hold_labels command again to finish it")
    return out


def prepare_out(out: Path, cfg: TrainConfig, model: RegNet) -> None:
    """Creates ``out``, proves it writable (a temporary file made and removed), checks that the disk
    holds the run's checkpoints (estimated from the model's size) and removes the ``*.pt.*.tmp`` files
    an earlier run killed while saving left behind."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write-test.", dir=out)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise InputError(f"--out {out}: cannot write there ({e.strerror or e})") from None
    weights = sum(t.numel() * t.element_size() for t in model.state_dict().values())
    need = weights * (cfg.epochs + 2 * 3)  # an epoch_XXX.pt per epoch, last.pt (weights + Adam) and its temp copy
    free = shutil.disk_usage(out).free
    if free < need:
        raise InputError(f"--out {out}: {free / 1e6:.0f} MB free, the run's checkpoints need about {need / 1e6:.0f} MB")
    for pattern in ("*.pt.*.tmp", ".metrics.jsonl.*.tmp"):  # the temp names of save_checkpoint / write_text_atomic
        for stale in out.glob(pattern):
            stale.unlink(missing_ok=True)


def _save(path: Path, model: RegNet, meta: dict, extra: dict | None = None) -> None:
    from .checkpoint import save_checkpoint

    try:
        save_checkpoint(path, model, meta=meta, extra_state=extra)
    except OSError as e:  # a full disk or a folder removed under the run: the temp file is gone already
        raise InputError(f"--out {path.parent}: cannot write {path.name} ({e.strerror or e})") from None


class Resumed(NamedTuple):
    """Where a resumed run goes on: its next epoch and the history so far."""

    epoch: int
    history: list[dict]


def resume_from(last: Path, cfg: TrainConfig, model: RegNet, opt: torch.optim.Optimizer) -> Resumed:
    """Loads the weights, optimiser and random state of ``last`` into ``model`` and ``opt`` after checking
    that it is a run's own last.pt trained with the same settings; raises InputError / CheckpointError."""
    import torch

    from .checkpoint import checkpoint_meta, read_checkpoint

    if not last.exists():
        epochs = sorted(last.parent.glob("epoch_[0-9][0-9][0-9].pt"))
        if epochs:
            raise InputError(f"--resume: {last} is missing (the run was stopped while writing it?) and "
                             f"{epochs[-1].name} holds weights only: start again without --resume, or "
                             f"fine-tune with --init {epochs[-1]}")
        raise InputError(f"--resume: no run to continue in --out {last.parent} (no last.pt)")
    check_checkpoint_file(last, "--resume")
    blob = read_checkpoint(last)
    if "extra_state" not in blob:
        raise InputError(f"--resume: {last} holds weights only, no optimiser state (a copy of an epoch_XXX.pt?): "
                         "restore the run's own last.pt, or fine-tune from it with --init")
    meta = checkpoint_meta(blob, last)
    stored = meta.get("train_config", meta.get("args", {}))
    conflicts = cfg.resume_conflicts(stored if isinstance(stored, dict) else {})
    if conflicts:
        free = ", ".join(flag_name(k) for k in RESUMABLE if k not in ("resume", "out"))
        raise InputError(f"--resume: {last} was trained with other settings: {'; '.join(conflicts)}; resume with "
                         f"the run's settings (only {free} may change)")
    try:
        stored_model = ModelConfig.from_json(blob["model_config"])
    except (ValueError, TypeError) as e:
        raise CheckpointError(f"{last} holds an invalid configuration: {e}") from None
    if stored_model != model.config:
        diff = [f.name for f in fields(ModelConfig) if getattr(stored_model, f.name) != getattr(model.config, f.name)]
        raise InputError(f"--resume: {last} was trained with another model configuration (ModelConfig "
                         f"{', '.join(diff)}: --preset/--variant/--points/--assignment/--crop-margin/--refine-samples)")
    try:
        model.load_state_dict(blob["state_dict"])
        ex = blob["extra_state"]
        opt.load_state_dict(ex["optimizer"])
        torch.set_rng_state(ex["rng"]["torch"])
        epoch = int(ex["epoch"])
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        raise CheckpointError(f"{last}: its training state is damaged ({' '.join(str(e).split())[:200]})") from None
    history = meta.get("history", [])
    return Resumed(epoch + 1, history if isinstance(history, list) else [])


def init_weights(model: RegNet, init: str) -> tuple[list[str], list[str]]:
    """``--init``: copies the matching tensors of checkpoint ``init`` into ``model``; returns the names
    left at their initial values and those widened for colour (an xyz-only checkpoint into an rgb model,
    :func:`init_from`). Refuses a checkpoint that fits under half of the backbone."""
    from .checkpoint import read_checkpoint

    blob = read_checkpoint(init)
    try:
        ck_rgb = bool(json.loads(blob["model_config"]).get("use_rgb", True))
    except (ValueError, TypeError, KeyError, AttributeError, RecursionError) as e:
        raise CheckpointError(f"--init {init} holds an invalid configuration: {e}") from None
    extra = model.config.in_channels if (model.config.use_rgb and not ck_rgb) else 0
    loaded, fresh, widened = init_from(model, blob["state_dict"], extra_inputs=extra)
    n_bb = sum(k.startswith("backbone.") for k in model.state_dict())
    if sum(k.startswith("backbone.") for k in loaded) < n_bb / 2:
        raise InputError(f"--init {init} does not fit this model (fewer than half of the backbone tensors have "
                         "the same name and shape)")
    return fresh, widened


def epoch_batches(n: int, cfg: TrainConfig, epoch: int, rank: int = 0, world: int = 1) -> list[np.ndarray]:
    """The view indices of each step of ``epoch`` on process ``rank`` (a seeded permutation, sharded, cut
    into batches, capped at ``max_steps``)."""
    import numpy as np

    order = np.random.default_rng([cfg.seed, epoch]).permutation(n)[rank::world]
    batches = [order[i : i + cfg.batch_size] for i in range(0, len(order), cfg.batch_size)]
    return batches[: cfg.max_steps] if cfg.max_steps else batches


def epoch_loader(ds: ViewDataset, batches: list[np.ndarray], cfg: TrainConfig) -> torch.utils.data.DataLoader:
    """The epoch's collated batches ``(xyz, rgb, [SceneTargets])`` in the order of ``batches``, loaded by
    ``cfg.workers`` processes ahead of the model (two batches each); every item is sampled from its own
    (seed, epoch, index) generator, so any number of workers gives the same batches. Its shuffling
    generator is seeded apart from torch's global one, which the run's dropout uses."""
    import torch

    from .dataset import collate

    return torch.utils.data.DataLoader(
        ds, batch_sampler=[b.tolist() for b in batches], collate_fn=collate, num_workers=cfg.workers,
        prefetch_factor=2 if cfg.workers else None, generator=torch.Generator().manual_seed(cfg.seed))


def _targets_to(targets: list[SceneTargets], device: torch.device) -> list[SceneTargets]:
    import torch

    if device.type == "cpu":
        return targets
    return [dataclasses.replace(t, **{f.name: getattr(t, f.name).to(device) for f in fields(t)
                                      if isinstance(getattr(t, f.name), torch.Tensor)}) for t in targets]


def train(cfg: TrainConfig) -> dict:
    """Runs (or, with ``resume``, continues) the run ``cfg``; returns ``{"history": [one record per epoch]}``.

    Every setting, data file and the output folder are checked before the first step; problems raise
    :class:`InputError` or :class:`CheckpointError` with one line saying what is wrong."""
    if cfg.init:
        check_checkpoint_file(cfg.init, "--init")  # before the data checks: a FIFO or folder is named at once
    for root in cfg.data:
        check_folder(root, "--data")
    import torch  # torch and the network from here on, after the checks that need neither
    import torch.distributed as dist
    from tqdm import tqdm

    from ..viz.raster import write_curve_png
    from .dataset import ViewDataset
    from .network import RegNet
    from .precision import choose_precision

    rank, world = _ddp()
    device = torch_device(cfg.device)
    precision = choose_precision(cfg.precision, device)
    out = Path(cfg.out)
    files, gripper = data_files(cfg, progress=rank == 0 and not cfg.quiet)
    train_files, val_files = split_files(files, cfg.val_fraction, cfg.seed)
    if not train_files:
        raise InputError(f"--val-fraction {cfg.val_fraction} holds out every scene of --data: none is left to train on")
    mcfg = cfg.model_config()
    torch.manual_seed(cfg.seed)
    model = RegNet(mcfg, gripper).to(device)
    if rank == 0:
        prepare_out(out, cfg, model)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    start_epoch, history = 0, []
    if cfg.init:
        fresh, widened = init_weights(model, cfg.init)
        if fresh and rank == 0 and not cfg.quiet:
            print(f"regnet.train: --init left {len(fresh)} tensors at their initial values (not in {cfg.init} "
                  f"with this shape): {', '.join(fresh[:6])}{' ...' if len(fresh) > 6 else ''}", flush=True)
        if widened and rank == 0 and not cfg.quiet:
            print(f"regnet.train: --init {cfg.init} is xyz only: the colour inputs of {', '.join(widened)} "
                  "start at zero (the model starts as its function)", flush=True)
    if cfg.resume:
        start_epoch, history = resume_from(out / "last.pt", cfg, model, opt)
    ddp_model = torch.nn.parallel.DistributedDataParallel(model, find_unused_parameters=True) if world > 1 else model
    ds = ViewDataset(cfg.data[0], mcfg.num_points, gripper, augment=not cfg.no_augment, seed=cfg.seed, files=train_files,
                     hold=hold_labels(cfg, train_files), hold_target=cfg.hold_target)
    meta_base = {"data": [os.path.abspath(d) for d in cfg.data], "val_files": len(val_files),
                 "train_files": len(train_files), "train_config": cfg.to_dict(), "precision": precision.to_dict()}
    steps_per_epoch = len(epoch_batches(len(ds), cfg, 0, rank, world))
    if rank == 0 and not cfg.quiet:
        print(f"regnet.train: precision {precision.name} ({precision.reason})", flush=True)
    for epoch in range(start_epoch, cfg.epochs):
        ds.epoch = epoch
        batches = epoch_batches(len(ds), cfg, epoch, rank, world)
        loader = epoch_loader(ds, batches, cfg)
        gen = torch.Generator().manual_seed(cfg.seed * 1000 + epoch * 10 + rank)
        model.train()
        sums: dict[str, float] = {}
        t0, lr = time.time(), cfg.lr
        bar = tqdm(loader, desc=f"epoch {epoch}", disable=rank != 0 or cfg.quiet, leave=False, total=len(batches))
        for step, (xyz, rgb, targets) in enumerate(bar, 1):
            lr = learning_rate(cfg, epoch, step - 1, steps_per_epoch)
            for g in opt.param_groups:
                g["lr"] = lr
            xyz, rgb = xyz.to(device), rgb.to(device)
            with precision.autocast():
                res = ddp_model(xyz, rgb if mcfg.use_rgb else None, _targets_to(targets, device), generator=gen)
            loss = res.losses["total"].float()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            for k in LOSS_KEYS:
                if k in res.losses:
                    sums[k] = sums.get(k, 0.0) + float(res.losses[k].detach())
            bar.set_postfix(loss=f"{float(loss.detach()):.3f}")
            if cfg.save_every and step % cfg.save_every == 0 and rank == 0:
                # weights only (no optimiser state): for metric-versus-training curves, not for --resume
                _save(out / f"epoch_{epoch:03d}_step_{step:05d}.pt", model,
                      {"epoch": epoch, "step": step, "views_seen": step * cfg.batch_size * world,
                       "seconds": round(time.time() - t0, 2), "train_config": cfg.to_dict(),
                       "precision": precision.to_dict()})
        rec = {"epoch": epoch, "steps": len(batches), "seconds": round(time.time() - t0, 2), "lr": lr,
               **{k: v / max(1, len(batches)) for k, v in sums.items()}}
        if world > 1:
            t = torch.tensor([rec.get(k, 0.0) for k in LOSS_KEYS], device=device)
            dist.all_reduce(t)
            rec.update({k: float(v) / world for k, v in zip(LOSS_KEYS, t) if k in rec})
        history.append(rec)
        if rank == 0:
            meta = {**meta_base, "history": history}
            extra = {"optimizer": opt.state_dict(), "rng": {"torch": torch.get_rng_state()}, "epoch": epoch}
            _save(out / f"epoch_{epoch:03d}.pt", model, meta)
            _save(out / "last.pt", model, meta, extra)
            write_text_atomic(out / "metrics.jsonl", "".join(json.dumps(r) + "\n" for r in history), "--out")
            write_curve_png(out / "loss.png", {k: [h.get(k, float("nan")) for h in history] for k in ("total", "score", "grn", "refine")})
            if not cfg.quiet:
                print(json.dumps(rec), flush=True)
    if dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()
    return {"history": history}


def init_from(model: torch.nn.Module, state: dict[str, torch.Tensor],
              extra_inputs: int = 0) -> tuple[list[str], list[str], list[str]]:
    """Copies every tensor of ``state`` whose name and shape match into ``model``.

    With ``extra_inputs = c`` (an xyz-only checkpoint into an rgb model: ``c`` = 3), a 2-D weight of
    ``state`` with ``c`` input columns fewer than the model's is copied into the model's first columns
    and the last ``c`` are set to zero. The colour inputs are the last columns of every layer that takes
    them (the first set abstraction's ``[relative xyz, rgb]``, the last feature propagation's
    ``[interpolated, rgb]``), so the widened model computes exactly the checkpoint's function, whatever
    the colours, and training starts from it and learns what colour adds.

    Returns ``(loaded, fresh, widened)`` names; ``fresh`` keep their initial values (another
    variant's heads, or the first layer of a model whose inputs differ otherwise)."""
    import torch

    own = model.state_dict()
    take = {k: v for k, v in state.items() if k in own and own[k].shape == v.shape}
    widened = []
    if extra_inputs > 0:
        for k, v in state.items():
            o = own.get(k)
            if (k not in take and o is not None and v.dim() == 2 and o.dim() == 2 and o.shape[0] == v.shape[0]
                    and o.shape[1] == v.shape[1] + extra_inputs):
                w = torch.zeros_like(o)
                w[:, : v.shape[1]] = v
                take[k] = w
                widened.append(k)
    model.load_state_dict(take, strict=False)
    return sorted(take), sorted(k for k in own if k not in take), sorted(widened)
