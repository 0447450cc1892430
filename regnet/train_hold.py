"""``python -m regnet.train_hold``: train HoldNet (:mod:`regnet.model.holdnet`) on generator views and their
analytic hold labels.

Each view of each ``--data`` folder (with the ``--hold-labels`` of ``python -m datagen.hold_labels --method
analytic`` for it, in the same order) gives up to ``--per-view`` of its scene's labelled grasps that the view
sees (8 or more of its points, voxel-downsampled as the detector's capture, within 2 cm of the closing centre),
at most half of them not holding (margin <= 1) and the rest holding; their inputs are
:func:`~regnet.model.holdnet.hold_net_inputs` of the view's points. A seeded tenth of the scenes is held out
and scored after every epoch (ROC AUC and accuracy against the label). The run folder gets
``metrics.jsonl`` (one line per epoch), ``last.holdnet.pt`` (the state after the last finished epoch:
``--resume`` continues from it to the same result as an uninterrupted run) and, at the end,
``holdnet.pt``; ``last.holdnet.pt`` is then removed. Bad input ends with exit 2 and one line on stderr.
"""

from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .cli import ArgumentParser, int_in, number_in, run
from .core.inputs import InputError


@dataclass(frozen=True)
class HoldTrainConfig:
    """A HoldNet training run (the command line, saved in the weights' meta)."""

    data: tuple[str, ...]
    hold_labels: tuple[str, ...]
    out: str
    epochs: int = 4
    batch: int = 128
    lr: float = 1e-3
    weight_decay: float = 1e-4
    per_view: int = 96
    holdout: float = 0.1
    seed: int = 0
    threads: int = 0

    def to_dict(self) -> dict:
        return asdict(self)


def hold_samples(data: tuple[str, ...], labels: tuple[str, ...], net_cfg, gripper, per_view: int, seed: int,
                 voxel: float, progress: bool = True) -> dict[str, np.ndarray]:
    """The training samples of every view (module docstring): ``x``, ``gravity``, ``y`` (margin > 1) and
    ``scene`` (``folder index * 10**6 + scene index``)."""
    from scipy.spatial import cKDTree
    from tqdm import tqdm

    from .model.dataset import read_hold_labels, view_files
    from .model.holdnet import hold_net_inputs
    from .pipeline.capture import voxel_downsample

    X, G, Y, S = [], [], [], []
    for k, (d, lab) in enumerate(zip(data, labels)):
        margins = read_hold_labels(lab, d)
        files = view_files(d)
        if not files:
            raise InputError(f"--data {d}: no generator view files (*_view_*.npz)")
        for f in tqdm(files, disable=not progress, unit="view", desc=os.path.basename(os.path.normpath(d)), file=sys.stderr):
            with np.load(f) as v:
                scene = int(v["scene_index"])
                if scene not in margins:
                    raise InputError(f"--hold-labels {lab}: no labels for scene {scene} of --data {d}")
                m = margins[scene]
                T = np.asarray(v["grasp_poses"], np.float64)
                if len(T) != len(m):
                    raise InputError(f"--hold-labels {lab}: scene {scene} has {len(m)} margins for {len(T)} grasps")
                pts = voxel_downsample(np.asarray(v["points"], np.float64), voxel)[0]
                centres = np.asarray(v["grasp_closing_centers"], np.float64)
            if not len(T) or not len(pts):
                continue
            seen = np.array([len(q) for q in cKDTree(pts).query_ball_point(centres, 0.02)]) >= 8
            rng = np.random.default_rng([seed, k, scene, len(X)])
            neg = rng.permutation(np.flatnonzero(seen & (m <= 1.0)))[: per_view // 2]
            pos = rng.permutation(np.flatnonzero(seen & (m > 1.0)))[: per_view - len(neg)]
            idx = np.concatenate([pos, neg])
            if not len(idx):
                continue
            x, g = hold_net_inputs(pts, T[idx], gripper, net_cfg, seed=int(rng.integers(2**31)))
            X.append(x.astype(np.float16))
            G.append(g)
            Y.append(m[idx] > 1.0)
            S.append(np.full(len(idx), k * 10**6 + scene, np.int64))
    if not X:
        raise InputError("--data: no labelled grasp seen in any view")
    return {"x": np.concatenate(X), "gravity": np.concatenate(G), "y": np.concatenate(Y), "scene": np.concatenate(S)}


def train_hold(cfg: HoldTrainConfig, resume: bool = False, progress: bool = True) -> Path:
    """The run (module docstring); returns the path of ``holdnet.pt``."""
    import torch
    from torch import nn

    from .core.atomic import write_text_atomic
    from .eval.protocol import roc_auc
    from .model.dataset import dataset_gripper
    from .model.holdnet import HoldNet, HoldNetConfig, load_hold_net, save_hold_net
    from .pipeline.capture import CaptureConfig

    if len(cfg.data) != len(cfg.hold_labels):
        raise InputError(f"--hold-labels: {len(cfg.hold_labels)} folders for {len(cfg.data)} --data folders")
    grippers = [dataset_gripper(d) for d in cfg.data]
    for d, g in zip(cfg.data, grippers):
        if g is None:
            raise InputError(f"--data {d}: its manifest records no gripper")
        if g != grippers[0]:
            raise InputError(f"--data {d}: another gripper than --data {cfg.data[0]}")
    gripper = grippers[0]
    out = Path(cfg.out)
    last = out / "last.holdnet.pt"
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a folder")
    if resume and not last.exists():
        raise InputError(f"--resume: {last} does not exist (nothing to resume)")
    if not resume and (out / "metrics.jsonl").exists():
        raise InputError(f"--out {out}: holds a run already (continue it with --resume, or use another folder)")
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    net_cfg = HoldNetConfig()
    samples = hold_samples(cfg.data, cfg.hold_labels, net_cfg, gripper, cfg.per_view, cfg.seed,
                           CaptureConfig().voxel_size, progress)
    X = torch.from_numpy(samples["x"].astype(np.float32))
    Gv = torch.from_numpy(samples["gravity"])
    Y = torch.from_numpy(samples["y"].astype(np.float32))
    scenes = np.unique(samples["scene"])
    rng = np.random.default_rng([cfg.seed, 1])
    held_out = rng.choice(scenes, max(1, int(round(cfg.holdout * len(scenes)))), replace=False)
    va = np.flatnonzero(np.isin(samples["scene"], held_out))
    tr = np.flatnonzero(~np.isin(samples["scene"], held_out))
    steps_per_epoch = len(tr) // cfg.batch
    if steps_per_epoch < 1:
        raise InputError(f"--batch {cfg.batch}: more than the {len(tr)} training samples")
    torch.manual_seed(cfg.seed)
    meta = {"train": cfg.to_dict(), "samples": int(len(tr)), "held_out_samples": int(len(va)),
            "command": "python -m regnet.train_hold " + " ".join(sys.argv[1:])}
    net = HoldNet(net_cfg, gripper, meta)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, cfg.lr, total_steps=cfg.epochs * steps_per_epoch, pct_start=0.05)
    start = 0
    if resume:
        old, extra = load_hold_net(last, with_extra=True)
        if json.loads(json.dumps(old.meta.get("train"))) != json.loads(json.dumps(cfg.to_dict())):
            raise InputError(f"--resume: {last} is a run with other settings")
        net.load_state_dict(old.state_dict())
        opt.load_state_dict(extra["optimizer"])
        sched.load_state_dict(extra["scheduler"])
        start = int(extra["epoch"]) + 1
    metrics = out / "metrics.jsonl"
    out.mkdir(parents=True, exist_ok=True)
    for epoch in range(start, cfg.epochs):
        net.train()
        order = np.random.default_rng([cfg.seed, 2, epoch]).permutation(tr)
        flips = torch.from_numpy(np.random.default_rng([cfg.seed, 3, epoch]).random(len(order)) < 0.5)
        t0, total = time.perf_counter(), 0.0
        for b in range(steps_per_epoch):
            i = torch.from_numpy(order[b * cfg.batch:(b + 1) * cfg.batch])
            x, g, y = X[i].clone(), Gv[i].clone(), Y[i]
            flip = flips[b * cfg.batch:(b + 1) * cfg.batch]  # the same grasp turned 180 degrees about its approach
            x[flip, :, 1:3] *= -1
            g[flip, 1:3] *= -1
            loss = nn.functional.binary_cross_entropy_with_logits(net(x, g), y)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += float(loss.detach())
        net.eval()
        with torch.no_grad():
            p = torch.cat([torch.sigmoid(net(X[va[j:j + 512]], Gv[va[j:j + 512]])) for j in range(0, len(va), 512)]).numpy()
        yv = samples["y"][va]
        row = {"epoch": epoch, "seconds": round(time.perf_counter() - t0, 1), "loss": round(total / steps_per_epoch, 4),
               "held_out_auc": round(roc_auc(p, yv), 4), "held_out_accuracy": round(float(((p > 0.5) == yv).mean()), 4)}
        save_hold_net(last, net, {"optimizer": opt.state_dict(), "scheduler": sched.state_dict(), "epoch": epoch})
        with open(metrics, "a") as fh:
            fh.write(json.dumps(row) + "\n")
        if progress:
            print(json.dumps(row), file=sys.stderr, flush=True)
    net.meta["metrics"] = [json.loads(line) for line in metrics.read_text().splitlines()]
    final = save_hold_net(out / "holdnet.pt", net)
    last.unlink(missing_ok=True)
    write_text_atomic(out / "config.json", json.dumps(cfg.to_dict(), indent=1), "--out")
    return final


def build_parser() -> ArgumentParser:
    d = HoldTrainConfig((), (), "")
    p = ArgumentParser(prog="python -m regnet.train_hold", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", nargs="+", required=True, help="generator folders")
    p.add_argument("--hold-labels", nargs="+", required=True, help="their analytic hold labels, in the same order")
    p.add_argument("--out", required=True, help="run folder")
    p.add_argument("--epochs", type=int_in(1, 1000), default=d.epochs, help=f"(default {d.epochs})")
    p.add_argument("--batch", type=int_in(1, 65536), default=d.batch, help=f"(default {d.batch})")
    p.add_argument("--lr", type=number_in(0, 1, lo_open=True), default=d.lr, help=f"peak learning rate (default {d.lr})")
    p.add_argument("--weight-decay", type=number_in(0, 1), default=d.weight_decay, help=f"(default {d.weight_decay})")
    p.add_argument("--per-view", type=int_in(2, 100000), default=d.per_view, help=f"grasps per view at most (default {d.per_view})")
    p.add_argument("--holdout", type=number_in(0, 1, lo_open=True, hi_open=True), default=d.holdout,
                   help=f"share of scenes held out (default {d.holdout})")
    p.add_argument("--seed", type=int_in(0, 2**31 - 1), default=d.seed, help=f"(default {d.seed})")
    p.add_argument("--threads", type=int_in(0, 256), default=d.threads, help="torch threads (0: torch's default)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last finished epoch")
    p.add_argument("--no-progress", action="store_true")
    return p


def main(argv=None) -> int:
    def body(args) -> int:
        cfg = HoldTrainConfig(tuple(args.data), tuple(args.hold_labels), args.out, args.epochs, args.batch, args.lr,
                              args.weight_decay, args.per_view, args.holdout, args.seed, args.threads)
        path = train_hold(cfg, resume=args.resume, progress=not args.no_progress)
        print(path)
        return 0

    return run(build_parser(), argv, body, interrupted="the epochs written so far are complete (continue with --resume)")


if __name__ == "__main__":
    sys.exit(main())
