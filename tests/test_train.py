"""Training: loss falls, checkpoints, exact resume, the 2-process DDP run, bad input."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import assert_exit_2
import torch

from regnet import load_checkpoint
from regnet.model.precision import choose_precision
from regnet.train import main as train_main

ROOT = Path(__file__).resolve().parents[1]
COMMON = ["--preset", "small", "--points", "2048", "--batch-size", "2", "--quiet", "--no-augment"]


@pytest.fixture(scope="module")
def data(procedural_views) -> Path:
    return procedural_views(views=2, seed=3)


def _history(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


@pytest.mark.slow
def test_training_lowers_the_loss_and_writes_checkpoints(data, tmp_path):
    run = tmp_path / "run"
    assert train_main(["--data", str(data), "--out", str(run), "--epochs", "6", "--lr", "2e-3", *COMMON]) == 0
    h = _history(run)
    assert [r["epoch"] for r in h] == list(range(6))
    assert h[-1]["total"] < 0.7 * h[0]["total"], [r["total"] for r in h]
    assert (run / "loss.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    model, meta = load_checkpoint(run / "epoch_005.pt")
    assert model.config.num_points == 2048 and len(meta["history"]) == 6
    assert meta["precision"] == choose_precision("auto").to_dict()  # the default: this machine's choice, recorded


@pytest.mark.slow
def test_resume_continues_a_killed_run_exactly(data, tmp_path, monkeypatch):
    import regnet.model.training as T

    full, part = tmp_path / "full", tmp_path / "part"
    run = ["--epochs", "2", "--lr-schedule", "cosine", "--warmup-steps", "1", *COMMON]
    assert train_main(["--data", str(data), "--out", str(full), *run]) == 0
    lrs = [r["lr"] for r in _history(full)]
    assert lrs[0] > lrs[1] > 0  # the per-step cosine schedule decays the rate
    real = T.write_text_atomic

    def interrupt(*a):  # Ctrl-C right after epoch 0's checkpoints
        real(*a)
        raise KeyboardInterrupt

    monkeypatch.setattr(T, "write_text_atomic", interrupt)
    assert train_main(["--data", str(data), "--out", str(part), *run]) == 130
    monkeypatch.setattr(T, "write_text_atomic", real)
    (part / "epoch_001.pt.x1y2.tmp").write_bytes(b"torn")  # what a SIGKILL during a save leaves
    assert train_main(["--data", str(data), "--out", str(part), "--resume", *run]) == 0
    assert not list(part.glob("*.tmp"))  # stale temp files are cleaned up
    a, _ = load_checkpoint(full / "last.pt")
    b, _ = load_checkpoint(part / "last.pt")
    for (k, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items()):
        assert torch.equal(x, y), k
    assert _history(full) == [{**r, "seconds": _history(full)[i]["seconds"]} for i, r in enumerate(_history(part))]


@pytest.mark.slow
def test_two_process_ddp_run(data, tmp_path):
    run = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    r = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2", "--master-port", "29517",
         "-m", "regnet.train", "--data", str(data), "--out", str(run), "--epochs", "1", *COMMON],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=300,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    h = _history(run)
    assert len(h) == 1 and h[0]["steps"] == 1  # 4 views, 2 processes, batch 2: one step each
    load_checkpoint(run / "last.pt")


def _fails(capsys, argv: list[str], *words: str) -> str:
    """Runs the command; asserts exit 2 and one stderr line holding every word."""
    return assert_exit_2(train_main, argv, capsys, *words)


def test_bad_input(tmp_path, capsys):
    _fails(capsys, ["--data", str(tmp_path / "nope"), "--out", str(tmp_path / "r")], "is not a folder")
    _fails(capsys, ["--data", str(tmp_path), "--out", str(tmp_path / "r")], "no generator view files", str(tmp_path))
    (tmp_path / "x_view_0.npz").write_bytes(b"")  # a name that matches, nothing inside
    _fails(capsys, ["--data", str(tmp_path), "--out", str(tmp_path / "r2")], "x_view_0.npz")
    _fails(capsys, ["--data", str(tmp_path), "--out", str(tmp_path / "r"), "--batch-size", "x"], "--batch-size")


@pytest.mark.parametrize("flags, words", [
    (["--lr", "nan"], "--lr nan"),
    (["--lr", "-1"], "--lr -1"),
    (["--points", "10"], "--points 10"),
    (["--val-fraction", "1"], "--val-fraction 1"),
    (["--val-fraction", "2"], "--val-fraction 2"),
    (["--max-steps", "-1"], "--max-steps -1"),
    (["--epochs", "0"], "--epochs 0"),
    (["--seed", "-1"], "--seed -1"),
    (["--crop-margin", "inf"], "--crop-margin inf"),
    (["--workers", "-2"], "--workers -2"),
])
def test_bad_settings_are_refused_before_any_data_is_read(flags, words, tmp_path, capsys):
    _fails(capsys, ["--data", str(tmp_path / "never-read"), "--out", str(tmp_path / "r"), *flags], words)
    assert not (tmp_path / "r").exists()


def test_settings_that_need_the_data_or_the_machine(data, tmp_path, capsys):
    _fails(capsys, ["--data", str(data), "--out", str(tmp_path / "r"), "--val-fraction", "0.9", *COMMON],
           "--val-fraction 0.9", "none is left")  # 2 scenes: 0.9 holds out both
    if not torch.cuda.is_available():
        _fails(capsys, ["--data", str(data), "--out", str(tmp_path / "r"), "--device", "cuda", *COMMON], "--device cuda")
    blocker = tmp_path / "file"
    blocker.write_text("in the way")  # --out below a file: not creatable (mode 555 does not stop root)
    _fails(capsys, ["--data", str(data), "--out", str(blocker / "run"), *COMMON], "--out", "cannot write")


def test_a_full_disk_is_refused_before_training(data, tmp_path, capsys, monkeypatch):
    import shutil

    from types import SimpleNamespace

    monkeypatch.setattr(shutil, "disk_usage", lambda p: SimpleNamespace(total=10**9, used=10**9 - 1000, free=1000))
    _fails(capsys, ["--data", str(data), "--out", str(tmp_path / "r"), *COMMON], "MB free")
    assert not list((tmp_path / "r").glob("*.pt"))


def test_resume_refuses_other_settings_and_foreign_checkpoints(data, tmp_path, capsys):
    import shutil

    run = tmp_path / "run"
    one = ["--data", str(data), "--out", str(run), "--epochs", "1", "--max-steps", "1", *COMMON]
    _fails(capsys, [*one, "--resume"], "no run to continue")
    assert train_main(one) == 0
    err = _fails(capsys, [*one, "--resume", "--seed", "3", "--lr", "0.01", "--batch-size", "1"], "--resume")
    assert "--seed 0 (now 3)" in err and "--lr 0.001 (now 0.01)" in err and "--batch-size 2 (now 1)" in err
    _fails(capsys, [*one, "--resume", "--points", "4096"], "--points 2048 (now 4096)")
    # a longer run and another step cap are fine on resume (step schedule)
    assert train_main([*one, "--resume", "--epochs", "2", "--max-steps", "2"]) == 0
    assert [r["steps"] for r in _history(run)] == [1, 2]
    # last.pt replaced by a copy of an epoch file (weights only): refused, with the way out
    shutil.copy(run / "epoch_000.pt", run / "last.pt")
    _fails(capsys, [*one, "--resume", "--epochs", "3"], "holds weights only", "--init")
    # killed while writing the first last.pt: refused clearly
    (run / "last.pt").unlink()
    _fails(capsys, [*one, "--resume", "--epochs", "3"], "last.pt is missing", "--init")


def test_data_files_are_checked_before_the_first_step(data, tmp_path, capsys):
    import shutil

    import numpy as np

    bad = tmp_path / "bad"
    shutil.copytree(data, bad)
    views = sorted(bad.glob("*_view_*.npz"))
    raw = views[-1].read_bytes()
    views[-1].write_bytes(raw[: len(raw) // 2])  # a truncated view
    _fails(capsys, ["--data", str(bad), "--out", str(tmp_path / "r"), *COMMON], views[-1].name, "truncated")
    assert not (tmp_path / "r").exists()  # nothing was trained or written
    with np.load(views[0]) as d:
        arrays = {k: d[k] for k in d.files}
    views[-1].write_bytes(raw)
    np.savez(views[0], **{k: v for k, v in arrays.items() if k != "grasp_poses"})
    _fails(capsys, ["--data", str(bad), "--out", str(tmp_path / "r"), *COMMON], views[0].name, "'grasp_poses'")
    arrays["points"][3] = np.nan
    np.savez(views[0], **arrays)
    _fails(capsys, ["--data", str(bad), "--out", str(tmp_path / "r"), *COMMON], views[0].name, "NaN")
    (bad / "manifest.json").write_text("{not json")
    _fails(capsys, ["--data", str(bad), "--out", str(tmp_path / "r"), *COMMON], "manifest.json")


def test_zero_and_two_workers_give_the_same_batches(data):
    from regnet.io.views import view_files
    from regnet.model.dataset import ViewDataset
    from regnet.geometry.gripper import GripperConfig
    from regnet.model.training import TrainConfig, epoch_batches, epoch_loader

    files = view_files(data)
    got = []
    for workers in (0, 2):
        cfg = TrainConfig(data=(str(data),), out="unused", points=2048, batch_size=3, workers=workers, seed=4)
        ds = ViewDataset(data, 2048, GripperConfig(), augment=True, seed=cfg.seed, files=files)
        ds.epoch = 1
        got.append(list(epoch_loader(ds, epoch_batches(len(ds), cfg, 1), cfg)))
    assert len(got[0]) == 2  # 4 views at batch 3
    for (x0, c0, t0), (x1, c1, t1) in zip(*got):
        assert torch.equal(x0, x1) and torch.equal(c0, c1)
        assert all(torch.equal(a.confidence, b.confidence) for a, b in zip(t0, t1))


def test_train_config_is_the_command_line_and_round_trips():
    from regnet.model.training import TrainConfig
    from regnet.train import build_parser, config_from_args

    p = build_parser()
    cfg = config_from_args(p.parse_args(["--data", "a", "b", "--out", "o", "--batch-size", "3", "--no-augment"]))
    assert cfg.data == ("a", "b") and cfg.batch_size == 3 and cfg.no_augment and cfg.lr == 1e-3
    assert TrainConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    assert "Adam's learning rate" in p.format_help()  # help text from the field


def test_precision_bf16_trains_under_bf16_autocast_and_records_it(data, tmp_path, monkeypatch):
    # one step, on every CPU: where bf16 is emulated (AVX2-only) a step costs ~6x an fp32 one
    from regnet.model.network import RegNet

    seen = []
    forward = RegNet.forward

    def spy(self, *a, **kw):
        seen.append((torch.is_autocast_enabled("cpu"), torch.get_autocast_dtype("cpu")))
        return forward(self, *a, **kw)

    monkeypatch.setattr(RegNet, "forward", spy)
    run = tmp_path / "bf16"
    assert train_main(["--data", str(data), "--out", str(run), "--epochs", "1", "--max-steps", "1", "--precision",
                       "bf16", *COMMON]) == 0
    assert seen == [(True, torch.bfloat16)]
    _, meta = load_checkpoint(run / "last.pt")
    assert meta["precision"]["precision"] == "bf16" and meta["precision"]["requested"] == "bf16"
    assert torch.isfinite(torch.tensor(_history(run)[0]["total"]))
    seen.clear()
    assert train_main(["--data", str(data), "--out", str(tmp_path / "fp32"), "--epochs", "1", "--max-steps", "1",
                       "--precision", "fp32", *COMMON]) == 0
    assert [enabled for enabled, _ in seen] == [False]


@pytest.mark.skipif(not choose_precision("auto").bf16,
                    reason="bf16 is emulated on this CPU (no AMX-BF16 / AVX512-BF16): 4 epochs would cost ~6x fp32")
@pytest.mark.slow
def test_bf16_training_lowers_the_loss(data, tmp_path):
    run = tmp_path / "bf16"
    assert train_main(["--data", str(data), "--out", str(run), "--epochs", "4", "--lr", "3e-3", "--precision", "bf16",
                       *COMMON]) == 0
    h = _history(run)
    assert h[-1]["total"] < 0.85 * h[0]["total"], [r["total"] for r in h]


def test_train_config_reads_an_older_runs_bf16_switch():
    from regnet.model.training import TrainConfig
    from regnet.train import build_parser, config_from_args

    d = TrainConfig(data=("a",), out="o").to_dict()
    assert d.pop("precision") == "auto"
    assert TrainConfig.from_dict({**d, "bf16": True}).precision == "bf16"
    assert TrainConfig.from_dict({**d, "bf16": False}).precision == "fp32"
    assert TrainConfig.from_dict(d).precision == "auto"
    p = build_parser()  # and an older run's recorded command line
    assert config_from_args(p.parse_args(["--data", "a", "--out", "o", "--bf16"])).precision == "bf16"
    assert "--bf16" not in p.format_help()


def test_init_fine_tunes_from_a_checkpoint_and_rejects_a_misfit(data, tmp_path, capsys):
    base = tmp_path / "base"
    assert train_main(["--data", str(data), "--out", str(base), "--epochs", "1", *COMMON]) == 0
    ft = tmp_path / "ft"
    assert train_main(["--data", str(data), "--out", str(ft), "--epochs", "1", "--seed", "1", "--init",
                       str(base / "last.pt"), *COMMON]) == 0
    # it starts from the trained weights: after its 2 steps it is nearer to them than the same run (seed 1)
    # without --init is (by weights, not by loss: 2 steps' losses move with the thread count)
    fresh = tmp_path / "fresh"
    assert train_main(["--data", str(data), "--out", str(fresh), "--epochs", "1", "--seed", "1", *COMMON]) == 0
    w_base, w_ft, w_fresh = (load_checkpoint(r / "last.pt")[0].state_dict() for r in (base, ft, fresh))

    def dist(a, b):
        return sum(float((a[k].float() - b[k].float()).pow(2).sum()) for k in a if a[k].is_floating_point()) ** 0.5

    assert dist(w_ft, w_base) < 0.2 * dist(w_fresh, w_base)
    # another variant takes the backbone and keeps its own heads fresh
    ds = tmp_path / "ds"
    assert train_main(["--data", str(data), "--out", str(ds), "--epochs", "1", "--variant", "direct_single",
                       "--init", str(base / "last.pt"), "--max-steps", "1", *COMMON]) == 0
    src = load_checkpoint(base / "last.pt")[0].state_dict()
    got = load_checkpoint(ds / "last.pt")[0].state_dict()
    assert "rn.cls.1.weight" not in got and got["grn.reg.1.weight"].shape != src["grn.reg.1.weight"].shape
    assert train_main(["--data", str(data), "--out", str(tmp_path / "bad"), "--epochs", "1", "--init",
                       str(base / "last.pt"), *COMMON, "--preset", "paper", "--points", "8192"]) == 2
    assert "does not fit this model" in capsys.readouterr().err  # another preset: nothing of the backbone fits


def test_save_every_writes_intermediate_weights(data, tmp_path):
    run = tmp_path / "run"
    assert train_main(["--data", str(data), "--out", str(run), "--epochs", "1", "--save-every", "1", *COMMON]) == 0
    steps = sorted(run.glob("epoch_000_step_*.pt"))
    assert [p.name for p in steps] == ["epoch_000_step_00001.pt", "epoch_000_step_00002.pt"]  # 4 views / batch 2
    (a, _), (b, meta) = (load_checkpoint(p) for p in steps)
    a, b = a.state_dict(), b.state_dict()
    assert any(not torch.equal(a[k], b[k]) for k in a)  # weights after step 1 differ from those after step 2
    assert meta["views_seen"] == 4 and meta["step"] == 2 and meta["train_config"]["save_every"] == 1


def test_loss_curve_has_a_written_legend():
    from regnet.viz.raster import curve_image

    img = curve_image({"total": [3.0, 2.0, 1.0], "refine": [1.0, 0.8, 0.5]})
    W = img.shape[1]
    for k in range(2):  # black letters right of each swatch, nothing right of a third (absent) entry
        box = img[9 + 14 * k : 19 + 14 * k, W - 104 : W - 50]
        assert (box.sum(-1) == 0).sum() >= 20
    assert (img[9 + 28 : 19 + 28, W - 104 : W - 50].sum(-1) == 0).sum() == 0


def test_views_carry_the_complete_scene_cloud_for_the_collision_label(data, tmp_path):
    import numpy as np

    from regnet.io.views import view_files
    from regnet.model.dataset import ViewDataset
    from regnet.geometry.gripper import GripperConfig

    ds = ViewDataset(data, 512, GripperConfig())
    _, _, t = ds[0]
    with np.load(view_files(data)[0]) as v, np.load(data / str(v["scene_file"])) as s:
        np.testing.assert_array_equal(t.scene_points.numpy(), s["scene_points"])
    # a view whose scene file is gone trains without the label instead of failing
    import shutil

    copy = tmp_path / "copy"
    copy.mkdir()
    shutil.copy(view_files(data)[0], copy)
    _, _, t2 = ViewDataset(copy, 512, GripperConfig())[0]
    assert t2.scene_points is None


def test_several_data_folders_train_together_and_must_share_a_gripper(data, tmp_path, capsys):
    run = tmp_path / "two"
    assert train_main(["--data", str(data), str(data), "--out", str(run), "--epochs", "1", *COMMON]) == 0
    _, meta = load_checkpoint(run / "last.pt")
    assert meta["data"] == [str(data.resolve())] * 2
    assert _history(run)[0]["steps"] == 4  # 2 x 4 views at batch 2
    other = tmp_path / "other"
    other.mkdir()
    (other / "x_view_0.npz").write_bytes(b"")
    m = json.loads((data / "manifest.json").read_text())
    m["gripper"]["width"] = 0.1
    (other / "manifest.json").write_text(json.dumps(m))
    _fails(capsys, ["--data", str(data), str(other), "--out", str(tmp_path / "bad"), "--epochs", "1", *COMMON],
           "different grippers")


def test_an_xyz_checkpoint_widens_into_an_rgb_model_that_starts_as_its_function(tmp_path):
    from regnet.model.checkpoint import save_checkpoint
    from regnet.model.config import ModelConfig
    from regnet.model.network import RegNet
    from regnet.model.training import init_weights

    torch.manual_seed(0)
    xyz = RegNet(ModelConfig.preset("small", "xyz_only", num_points=2048))
    with torch.no_grad():  # BN statistics away from their defaults, so the check covers the folded eval path
        for m in xyz.modules():
            if isinstance(m, torch.nn.BatchNorm1d):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 2.0)
    ck = save_checkpoint(tmp_path / "xyz.pt", xyz.eval())
    rgb = RegNet(ModelConfig.preset("small", "w_rn", num_points=2048))
    fresh, widened = init_weights(rgb, str(ck))
    assert fresh == [] and widened == ["backbone.fp.2.mlp.0.weight", "backbone.sa.0.mlp.0.weight"]
    w = rgb.state_dict()["backbone.sa.0.mlp.0.weight"]
    assert torch.equal(w[:, :3], xyz.state_dict()["backbone.sa.0.mlp.0.weight"]) and not w[:, 3:].any()
    g = torch.Generator().manual_seed(1)
    pts = torch.rand(1, 2048, 3, generator=g) * 0.2 + torch.tensor([0.0, 0.0, 0.05])
    rgb.eval()
    with torch.no_grad():
        f0, s0 = xyz.encode(pts, None)
        for _ in range(2):  # any colours: the colour inputs start at zero
            f1, s1 = rgb.encode(pts, torch.rand(1, 2048, 3, generator=g))
            assert torch.allclose(f0, f1, atol=1e-5) and torch.allclose(s0, s1, atol=1e-5)
    # an rgb checkpoint into an rgb model widens nothing; into an xyz model its first layers stay fresh
    ck2 = save_checkpoint(tmp_path / "rgb.pt", rgb)
    assert init_weights(RegNet(ModelConfig.preset("small", "w_rn", num_points=2048)), str(ck2)) == ([], [])
    fresh, widened = init_weights(RegNet(ModelConfig.preset("small", "xyz_only", num_points=2048)), str(ck2))
    assert widened == [] and fresh == ["backbone.fp.2.mlp.0.weight", "backbone.sa.0.mlp.0.weight"]
