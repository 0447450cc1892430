"""Forward pass of the REGNet model on one cloud: time, FLOPs and the matmul floor.

Run ``python -m benchmarks.forward [--preset paper] [--runs 10] [--threads 2] [--json PATH]``.

It measures this machine's dense matrix-multiply throughput (fp32 and bf16),
counts the FLOPs of one forward pass (``torch.utils.flop_counter``: the
convolutions and linear layers; the point-cloud kernels are not FLOP-counted),
and times ``model(points)`` in fp32 and under bf16 autocast (median of
``--runs`` after a warm-up) on a 25,600-point tabletop scene. The floor is
FLOPs / throughput: the time the dense layers alone would take at full matmul
speed. It also checks that bf16 keeps the grasps of fp32.
"""

from __future__ import annotations

import json
import statistics
import time

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from regnet import ModelConfig, RegNet, load_checkpoint
from regnet.geometry import rotation_distance
from regnet.model import backbone
from regnet.testing import tabletop_cloud

from .kernels import median_ms


def matmul_gflops(dtype: torch.dtype, n: int = 2048, runs: int = 10) -> float:
    a, b = torch.randn(n, n).to(dtype), torch.randn(n, n).to(dtype)
    a @ b
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - t)
    return 2 * n**3 / statistics.median(times) / 1e9


def grasp_agreement(a, b, top: int = 50, dist: float = 0.01, angle_deg: float = 10.0) -> float:
    """Fraction of ``b``'s top grasps with a grasp of ``a`` within ``dist`` and ``angle_deg``."""
    if len(b) == 0 or len(a) == 0:
        return float(len(a) == len(b))
    b = b[: min(top, len(b))]
    d = np.linalg.norm(b.origins[:, None] - a.origins[None], axis=-1)
    ok = []
    for i in range(len(b)):
        near = np.nonzero(d[i] < dist)[0]
        ang = rotation_distance(np.broadcast_to(b.rotations[i], (len(near), 3, 3)), a.rotations[near]) if len(near) else []
        ok.append(bool(len(near)) and bool(np.any(np.asarray(ang) < np.deg2rad(angle_deg))))
    return float(np.mean(ok))


def main(argv: list[str] | None = None) -> int:
    """Exit 0, or 2 with one line on stderr for bad arguments (checked before any timing)."""
    from regnet import cli

    return cli.guard("python -m benchmarks.forward", _main, argv)


def _main(argv: list[str]) -> int:
    from regnet import cli

    p = cli.ArgumentParser(prog="python -m benchmarks.forward", description=__doc__.splitlines()[0])
    cli.add_verbose(p)
    p.add_argument("--preset", default="paper", choices=["paper", "small"])
    p.add_argument("--weights", help="checkpoint to time (default: random weights of the preset)")
    p.add_argument("--runs", type=cli.int_in(1, 10_000), default=10, help="timed runs, 1 to 10,000")
    p.add_argument("--threads", type=cli.int_in(1, 1024), default=2, help="torch threads, 1 to 1024")
    p.add_argument("--points", type=cli.int_in(2048, 1_000_000), default=None,
                   help="points per cloud, 2048 to 1,000,000 (default: the preset's)")
    p.add_argument("--json", metavar="PATH")
    args = p.parse_args(argv)
    if args.json:
        cli.check_writable(args.json, "--json")
    if getattr(args, "weights", None):
        from regnet.checkpoint import check_checkpoint_file

        check_checkpoint_file(args.weights, "--weights")
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    if args.weights:
        model, _ = load_checkpoint(args.weights)
    else:
        overrides = {"num_points": args.points} if args.points else {}
        model = RegNet(ModelConfig.preset(args.preset, **overrides)).eval()
    cfg = model.config
    n = cfg.num_points
    xyz = torch.from_numpy(tabletop_cloud(n, 10, 0))[None]
    rgb = torch.from_numpy(np.random.default_rng(0).uniform(0, 1, (n, 3)).astype(np.float32))[None]
    res: dict[str, object] = {"preset": args.preset, "points": n, "threads": args.threads, "torch": torch.__version__,
                              "weights": args.weights or "random"}
    res["matmul_fp32_gflops"] = matmul_gflops(torch.float32)
    res["matmul_bf16_gflops"] = matmul_gflops(torch.bfloat16)
    with torch.no_grad():
        backbone.USE_FUSED = False  # the counter cannot see inside the fused op
        fc = FlopCounterMode(display=False)
        with fc:
            model(xyz, rgb)
        flops = fc.get_total_flops()
        backbone.USE_FUSED = True
        res["gflop"] = flops / 1e9
        res["forward_fp32_ms"] = median_ms(lambda: model(xyz, rgb), args.runs)

        def bf16():
            with torch.autocast("cpu", dtype=torch.bfloat16):
                return model(xyz, rgb)

        res["forward_bf16_ms"] = median_ms(bf16, args.runs)
        out32, out16 = model(xyz, rgb), bf16()
    res["floor_fp32_ms"] = 1000 * flops / (res["matmul_fp32_gflops"] * 1e9)
    res["floor_bf16_ms"] = 1000 * flops / (res["matmul_bf16_gflops"] * 1e9)
    res["bf16_max_confidence_diff"] = float((out32.confidence - out16.confidence).abs().max())
    g32 = model.detect(xyz[0].numpy(), rgb[0].numpy(), score_threshold=0.0)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        g16 = model.detect(xyz[0].numpy(), rgb[0].numpy(), score_threshold=0.0)
    res["bf16_top50_agreement"] = grasp_agreement(g32, g16)
    print("| preset | points | GFLOP | fp32 ms (floor) | bf16 ms (floor) | matmul fp32 / bf16 GFLOP/s | bf16 top-50 agreement |")
    print("|---|---|---|---|---|---|---|")
    print(f"| {args.preset} | {n} | {res['gflop']:.1f} | {res['forward_fp32_ms']:.0f} ({res['floor_fp32_ms']:.0f}) | "
          f"{res['forward_bf16_ms']:.0f} ({res['floor_bf16_ms']:.0f}) | {res['matmul_fp32_gflops']:.0f} / "
          f"{res['matmul_bf16_gflops']:.0f} | {res['bf16_top50_agreement']:.2f} |")
    if args.json:
        with open(args.json, "w") as f:  # checked by cli.check_writable before the work
            json.dump(res, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
