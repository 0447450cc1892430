"""One training step of REGNet, phase by phase: where the time of a step goes.

Run ``python -m benchmarks.train_step [--data DIR] [--rounds 6] [--threads 2] [--json PATH]``.

The model is the shipped weights' configuration (the small preset, 8,192
points; default ``regnet/weights/regnet_small.pt``), trained from those
weights with Adam as ``regnet.train`` does, on one batch of ``--batch`` views
(default 4) of ``--data`` (default: one freshly generated procedural scene in
a temporary folder). Each step is timed by phase:

* ``data``: reading and sampling the views (``ViewDataset``) and collating;
* ``encode``: backbone + Score Network; ``propose``: centre selection, grasp
  regions and the GRN; ``crop``: the RN's closing-area crops; ``refine``: the
  RN itself;
* the targets: ``match``, the GRN's ground-truth assignment (``RegNet.match``);
  ``rn_labels``, the RN's y (``match_refine`` / ``refine_labels``);
  ``scene_free``, its scene collision label;
* ``losses``: the rest of the forward pass (the loss formulas);
* ``backward`` and ``optimizer``.

Variants (fp32 and bf16 autocast, with the backbone's fused training max
or without it, :data:`regnet.model.backbone.FUSED_TRAINING_MAX`; each on its
own copy of the model) run
interleaved, one step each per round, so load from other processes on a shared
machine hits all of them alike; the medians over the rounds are reported, with
the load average before and after. Writes ``benchmarks/results/train_step.json``
by default.
"""

from __future__ import annotations

import copy
import json
import os
import statistics
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

# torch, the network and the data are imported in the functions that use them, after the command line's checks.

PHASES = ("data", "encode", "propose", "crop", "refine", "match", "rn_labels", "scene_free", "losses", "backward",
          "optimizer")
TARGET_FUNCTIONS = {"match_refine": "rn_labels", "refine_labels": "rn_labels", "scene_free": "scene_free"}
"""Label builders the network module calls inside the RN loss -> their phase."""
DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "train_step.json"
VARIANTS = {"fp32": (False, False), "bf16": (True, False), "fp32_fused_max": (False, True),
            "bf16_fused_max": (True, True)}
"""name -> (bf16 autocast, backbone.FUSED_TRAINING_MAX)."""


class PhaseTimer:
    """Accumulates wall seconds per phase name."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    @contextmanager
    def phase(self, name: str):
        t = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - t

    def wrap(self, name: str, fn):
        def timed(*a, **k):
            with self.phase(name):
                return fn(*a, **k)

        return timed


@contextmanager
def timed_model(model: network.RegNet, timer: PhaseTimer):
    """Times the stages of ``model``'s forward pass (instance methods) and the
    network module's label builders, restoring both afterwards."""
    from regnet.model import network

    for name in ("encode", "propose", "crop", "refine"):
        setattr(model, name, timer.wrap(name, getattr(model, name)))
    model.match = timer.wrap("match", model.match)
    saved = {f: getattr(network, f) for f in TARGET_FUNCTIONS}
    for f, fn in saved.items():
        setattr(network, f, timer.wrap(TARGET_FUNCTIONS[f], fn))
    try:
        yield model
    finally:
        for name in ("encode", "propose", "crop", "refine", "match"):
            del model.__dict__[name]
        for f, fn in saved.items():
            setattr(network, f, fn)


def train_step(model, opt, ds: ViewDataset, items: list[int], bf16: bool, seed: int) -> dict[str, float]:
    """One training step; returns the seconds of every phase of :data:`PHASES` and ``total``."""
    import torch

    from regnet.model.dataset import collate

    timer = PhaseTimer()
    t0 = time.perf_counter()
    with timer.phase("data"):
        xyz, rgb, targets = collate([ds[i] for i in items])
    gen = torch.Generator().manual_seed(seed)
    with timed_model(model, timer):
        t = time.perf_counter()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            out = model(xyz, rgb if model.config.use_rgb else None, targets, generator=gen)
        forward = time.perf_counter() - t
    loss = out.losses["total"].float()
    with timer.phase("backward"):
        opt.zero_grad(set_to_none=True)
        loss.backward()
    with timer.phase("optimizer"):
        opt.step()
    s = timer.seconds
    s["losses"] = forward - sum(s.get(k, 0.0) for k in ("encode", "propose", "crop", "refine", "match", "rn_labels",
                                                     "scene_free"))
    s["total"] = time.perf_counter() - t0
    return {k: s.get(k, 0.0) for k in (*PHASES, "total")}


def sample_data(folder: str) -> str:
    """One procedural scene (4 views) generated into ``folder``; returns it."""
    from datagen.__main__ import main as datagen_main

    if datagen_main(["--out", folder, "--scenes", "1", "--views", "4", "--objects", "procedural", "--seed", "0",
                     "--no-progress"]) != 0:
        raise SystemExit("benchmarks.train_step: could not generate the sample data")
    return folder


def main(argv: list[str] | None = None) -> int:
    """Exit 0, or 2 with one line on stderr for bad arguments (checked before any timing)."""
    from regnet import cli

    return cli.guard("python -m benchmarks.train_step", _main, argv)


def _main(argv: list[str]) -> int:
    from regnet import cli
    from regnet.core.atomic import check_writable

    p = cli.ArgumentParser(prog="python -m benchmarks.train_step", description=__doc__.splitlines()[0])
    cli.add_verbose(p)
    p.add_argument("--data", help="generator output folder (default: one procedural scene, generated)")
    p.add_argument("--weights", help="checkpoint to train from (default: the shipped weights)")
    p.add_argument("--batch", type=cli.int_in(1, 1024), default=4, help="views per step, 1 to 1024")
    p.add_argument("--rounds", type=cli.int_in(1, 10_000), default=6,
                   help="timed steps per variant, 1 to 10,000 (after one warm-up step)")
    p.add_argument("--threads", type=cli.int_in(1, 1024), default=1,
                   help="torch threads, 1 to 1024 (default 1: on a shared machine 2 threads oversubscribe and time noise)")
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    p.add_argument("--json", metavar="PATH", default=str(DEFAULT_OUT))
    args = p.parse_args(argv)
    if args.json:
        check_writable(args.json, "--json")
    if getattr(args, "weights", None):
        from regnet.core.inputs import check_checkpoint_file

        check_checkpoint_file(args.weights, "--weights")
    if args.data:
        from regnet.eval.protocol import check_data_folder

        check_data_folder(args.data)
    import torch  # torch, the network and the data from here on, after every check that needs none

    from regnet import load_checkpoint
    from regnet.io.views import dataset_gripper
    from regnet.model.dataset import ViewDataset
    from regnet.model import backbone

    torch.set_num_threads(args.threads)
    if args.weights is None:
        from regnet.core.defaults import DEFAULT_WEIGHTS

        args.weights = str(DEFAULT_WEIGHTS)
    base, _ = load_checkpoint(args.weights)
    with tempfile.TemporaryDirectory() as tmp:
        data = args.data or sample_data(os.path.join(tmp, "views"))
        ds = ViewDataset(data, base.config.num_points, dataset_gripper(data) or base.gripper, augment=True, seed=0)
        items = [i % len(ds) for i in range(args.batch)]
        runs = {}
        for v in args.variants:
            m = copy.deepcopy(base).train()
            runs[v] = (m, torch.optim.Adam(m.parameters(), lr=1e-3), [])
        load, default_max = [os.getloadavg()[0]], backbone.FUSED_TRAINING_MAX
        for r in range(args.rounds + 1):  # round 0 warms up
            for v, (m, opt, times) in runs.items():
                bf16, fused = VARIANTS[v]
                backbone.FUSED_TRAINING_MAX = fused
                t = train_step(m, opt, ds, items, bf16, seed=r)
                if r:
                    times.append(t)
        load.append(os.getloadavg()[0])
        backbone.FUSED_TRAINING_MAX = default_max
    res: dict[str, object] = {
        "weights": args.weights, "preset_points": base.config.num_points, "batch": args.batch, "threads": args.threads,
        "rounds": args.rounds, "torch": torch.__version__, "load_average_1min": load,
        "data": args.data or "one generated procedural scene", "variants": {},
    }
    print("| variant | steps/s | total s | " + " | ".join(PHASES) + " |")
    print("|---|---|---|" + "---|" * len(PHASES))
    for v, (_, _, times) in runs.items():
        med = {k: statistics.median(t[k] for t in times) for k in (*PHASES, "total")}
        spread = (min(t["total"] for t in times), max(t["total"] for t in times))
        res["variants"][v] = {"steps_per_second": 1.0 / med["total"], "median_seconds": med,
                              "total_seconds_min_max": spread}
        print(f"| {v} | {1.0 / med['total']:.3f} | {med['total']:.3f} | " + " | ".join(f"{med[k]:.3f}" for k in PHASES) + " |")
    if args.json:
        tmp = f"{args.json}.tmp"
        Path(tmp).write_text(json.dumps(res, indent=2))
        os.replace(tmp, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
