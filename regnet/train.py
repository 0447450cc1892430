"""``python -m regnet.train``: train REGNet on generator data.

All three stages jointly (L1 + L2 + L3), Adam at 1e-3 halved every 5 epochs
(the paper), the authors' colour augmentation, tqdm progress, a metrics log
(``metrics.jsonl``), a loss-curve PNG, a checkpoint every epoch
(``epoch_XXX.pt`` and ``last.pt``, written atomically) and ``--resume`` that
continues a killed run exactly: model, optimiser, scheduler, data order and
every random state are restored, so a resumed run gives the same result as an
uninterrupted one.

Multi-process training uses torch's distributed engine:
``torchrun --nproc-per-node 2 -m regnet.train ...`` (DDP; gloo on CPU, nccl
where GPUs exist); each process reads its own shard of every epoch.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from tqdm import tqdm

from .checkpoint import CheckpointError, read_checkpoint, save_checkpoint
from .data import ViewDataset, collate, dataset_gripper, view_files
from .geometry.gripper import GripperConfig
from .model.config import VARIANTS, ModelConfig
from .model.network import RegNet
from .raster import curve_image, write_curve_png  # noqa: F401  (curve_image: the loss plot, re-exported)

LOSS_KEYS = ("total", "score", "grn", "refine", "grn_cls", "grn_center", "grn_r", "grn_theta", "grn_score")


def split_files(files: list[str], val_fraction: float, seed: int) -> tuple[list[str], list[str]]:
    """A fixed split by scene (all views of a scene on one side)."""
    scenes = sorted({os.path.basename(f).split("_view_")[0] for f in files})
    rng = np.random.default_rng(seed)
    val = set(rng.choice(scenes, size=int(round(val_fraction * len(scenes))), replace=False).tolist()) if val_fraction > 0 else set()
    tr = [f for f in files if os.path.basename(f).split("_view_")[0] not in val]
    va = [f for f in files if os.path.basename(f).split("_view_")[0] in val]
    return tr, va


def _rng_state() -> dict:
    return {"torch": torch.get_rng_state()}


def _ddp() -> tuple[int, int]:
    if "WORLD_SIZE" in os.environ and int(os.environ["WORLD_SIZE"]) > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    if dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def train(args: argparse.Namespace) -> dict:
    rank, world = _ddp()
    out = Path(args.out)
    files, grippers = [], []
    for root in args.data:
        found = view_files(root)
        if not found:
            raise SystemExit(f"regnet.train: no generator view files (*_view_*.npz) under --data {root}")
        files += found
        grippers.append(dataset_gripper(root) or GripperConfig())
    gripper = grippers[0]
    if any(g != gripper for g in grippers[1:]):
        raise SystemExit("regnet.train: the --data folders were generated with different grippers "
                         f"({', '.join(str(g) for g in grippers)}); train on one gripper at a time")
    overrides = {"target_assignment": args.assignment}
    if args.points:
        overrides["num_points"] = args.points
    if args.crop_margin is not None:
        overrides["refine_crop_margin"] = args.crop_margin
    if args.refine_samples:
        overrides["refine_samples"] = args.refine_samples
    cfg = ModelConfig.preset(args.preset, variant=args.variant, **overrides)
    torch.manual_seed(args.seed)
    model = RegNet(cfg, gripper)
    opt = torch.optim.Adam(model.parameters(), lr=args.lr)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=5, gamma=0.5)
    start_epoch, history = 0, []
    last = out / "last.pt"
    if args.init:
        try:
            blob = read_checkpoint(args.init)
        except CheckpointError as e:
            raise SystemExit(f"regnet.train: --init: {e}") from None
        loaded, fresh = init_from(model, blob["state_dict"])
        n_bb = sum(k.startswith("backbone.") for k in model.state_dict())
        if sum(k.startswith("backbone.") for k in loaded) < n_bb / 2:
            raise SystemExit(f"regnet.train: --init {args.init} does not fit this model (fewer than half of the "
                             "backbone tensors have the same name and shape)")
        if fresh and rank == 0 and not args.quiet:
            print(f"regnet.train: --init left {len(fresh)} tensors at their initial values (not in {args.init} "
                  f"with this shape): {', '.join(fresh[:6])}{' ...' if len(fresh) > 6 else ''}", flush=True)
    if args.resume:
        if not last.exists():
            raise SystemExit(f"regnet.train: --resume given but {last} does not exist")
        try:
            blob = read_checkpoint(last)
        except CheckpointError as e:
            raise SystemExit(f"regnet.train: {e}") from None
        if ModelConfig.from_json(blob["model_config"]) != cfg:
            raise SystemExit(f"regnet.train: {last} was trained with another model configuration "
                             "(--preset/--variant/--points/--assignment/--crop-margin/--refine-samples)")
        model.load_state_dict(blob["state_dict"])
        ex = blob["extra_state"]
        opt.load_state_dict(ex["optimizer"])
        sched.load_state_dict(ex["scheduler"])
        torch.set_rng_state(ex["rng"]["torch"])
        start_epoch = int(ex["epoch"]) + 1
        history = json.loads(blob["meta"]).get("history", [])
    ddp_model = torch.nn.parallel.DistributedDataParallel(model, find_unused_parameters=True) if world > 1 else model
    train_files, val_files = split_files(files, args.val_fraction, args.seed)
    ds = ViewDataset(args.data[0], cfg.num_points, gripper, augment=not args.no_augment, seed=args.seed, files=train_files)
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    log_path = out / "metrics.jsonl"
    for epoch in range(start_epoch, args.epochs):
        ds.epoch = epoch
        order = np.random.default_rng([args.seed, epoch]).permutation(len(ds))[rank::world]
        batches = [order[i : i + args.batch_size] for i in range(0, len(order), args.batch_size)]
        if args.max_steps:
            batches = batches[: args.max_steps]
        gen = torch.Generator().manual_seed(args.seed * 1000 + epoch * 10 + rank)
        model.train()
        sums: dict[str, float] = {}
        t0, step = time.time(), 0
        bar = tqdm(batches, desc=f"epoch {epoch}", disable=rank != 0 or args.quiet, leave=False)
        for b in bar:
            xyz, rgb, targets = collate([ds[int(i)] for i in b])
            res = ddp_model(xyz, rgb if cfg.use_rgb else None, targets, generator=gen)
            loss = res.losses["total"]
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            for k in LOSS_KEYS:
                if k in res.losses:
                    sums[k] = sums.get(k, 0.0) + float(res.losses[k].detach())
            bar.set_postfix(loss=f"{float(loss.detach()):.3f}")
            step += 1
            if args.save_every and step % args.save_every == 0 and rank == 0:
                # weights only (no optimiser state): for metric-versus-training curves, not for --resume
                save_checkpoint(out / f"epoch_{epoch:03d}_step_{step:05d}.pt", model,
                                meta={"epoch": epoch, "step": step, "views_seen": step * args.batch_size * world,
                                      "seconds": round(time.time() - t0, 2), "args": _args_meta(args)})
        sched.step()
        rec = {"epoch": epoch, "steps": len(batches), "seconds": round(time.time() - t0, 2),
               "lr": opt.param_groups[0]["lr"], **{k: v / max(1, len(batches)) for k, v in sums.items()}}
        if world > 1:
            t = torch.tensor([rec.get(k, 0.0) for k in LOSS_KEYS])
            dist.all_reduce(t)
            rec.update({k: float(v) / world for k, v in zip(LOSS_KEYS, t) if k in rec})
        history.append(rec)
        if rank == 0:
            meta = {"history": history, "data": [os.path.abspath(d) for d in args.data], "val_files": len(val_files),
                    "train_files": len(train_files), "args": _args_meta(args)}
            extra = {"optimizer": opt.state_dict(), "scheduler": sched.state_dict(), "rng": _rng_state(), "epoch": epoch}
            save_checkpoint(out / f"epoch_{epoch:03d}.pt", model, meta=meta)
            save_checkpoint(last, model, meta=meta, extra_state=extra)
            with open(log_path, "a") as f:
                f.write(json.dumps(rec) + "\n")
            write_curve_png(out / "loss.png", {k: [h.get(k, float("nan")) for h in history] for k in ("total", "score", "grn", "refine")})
            if not args.quiet:
                print(json.dumps(rec), flush=True)
    if dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()
    return {"history": history}


def init_from(model: torch.nn.Module, state: dict[str, torch.Tensor]) -> tuple[list[str], list[str]]:
    """Copies every tensor of ``state`` whose name and shape match into ``model``.

    Returns ``(loaded, fresh)`` names; ``fresh`` keep their initial values
    (another variant's heads, or the first layer of an xyz-only model)."""
    own = model.state_dict()
    take = {k: v for k, v in state.items() if k in own and own[k].shape == v.shape}
    model.load_state_dict(take, strict=False)
    return sorted(take), sorted(k for k in own if k not in take)


def _args_meta(args: argparse.Namespace) -> dict:
    """The command line of a run, as stored in its checkpoints' meta."""
    return {k: v for k, v in vars(args).items() if k != "func"}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m regnet.train", description="Train REGNet on datagen views.")
    p.add_argument("--data", required=True, nargs="+", metavar="DIR",
                   help="generator output folder(s); several are trained on together (same gripper)")
    p.add_argument("--out", required=True, help="run folder (checkpoints, metrics.jsonl, loss.png)")
    p.add_argument("--preset", default="small", choices=["small", "paper"])
    p.add_argument("--variant", default="w_rn", choices=list(VARIANTS))
    p.add_argument("--points", type=int, default=None, help="override the preset's input size")
    p.add_argument("--assignment", default="min_loss", choices=["min_loss", "nearest"],
                   help="ground truth of each centre (ModelConfig.target_assignment; 'nearest' = the paper's)")
    p.add_argument("--crop-margin", type=float, default=None, metavar="M",
                   help="grow the RN's crop past the closing area by M metres (ModelConfig.refine_crop_margin)")
    p.add_argument("--refine-samples", type=int, default=None, help="override the preset's RN points per proposal")
    p.add_argument("--epochs", type=int, default=20)
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--val-fraction", type=float, default=0.0, help="scenes held out of training (kept in the meta)")
    p.add_argument("--max-steps", type=int, default=0, help="cap the steps per epoch (0 = all; for smoke tests)")
    p.add_argument("--no-augment", action="store_true", help="no colour augmentation")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from last.pt")
    p.add_argument("--init", help="start from the weights of this checkpoint (fine-tuning; a fresh optimiser)")
    p.add_argument("--save-every", type=int, default=0, metavar="STEPS",
                   help="also save the weights every STEPS steps of an epoch (epoch_XXX_step_YYYYY.pt)")
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    if args.epochs < 1 or args.batch_size < 1:
        p.error("--epochs and --batch-size must be >= 1")
    for d in args.data:
        if not os.path.isdir(d):
            p.error(f"--data {d} is not a folder")
    train(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
