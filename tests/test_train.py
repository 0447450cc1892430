"""Training: loss falls, checkpoints, exact resume, the 2-process DDP run, bad input."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from datagen.__main__ import main as datagen_main
from regnet import load_checkpoint
from regnet.train import main as train_main

ROOT = Path(__file__).resolve().parents[1]
COMMON = ["--preset", "small", "--points", "2048", "--batch-size", "2", "--quiet", "--no-augment"]


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("views")
    assert datagen_main(["--out", str(out), "--scenes", "2", "--views", "2", "--objects", "procedural",
                         "--scene-type", "simple", "--seed", "3", "--no-progress"]) == 0
    return out


def _history(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def test_training_lowers_the_loss_and_writes_checkpoints(data, tmp_path):
    run = tmp_path / "run"
    assert train_main(["--data", str(data), "--out", str(run), "--epochs", "6", "--lr", "2e-3", *COMMON]) == 0
    h = _history(run)
    assert [r["epoch"] for r in h] == list(range(6))
    assert h[-1]["total"] < 0.7 * h[0]["total"], [r["total"] for r in h]
    assert (run / "loss.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    model, meta = load_checkpoint(run / "epoch_005.pt")
    assert model.config.num_points == 2048 and len(meta["history"]) == 6


def test_resume_continues_a_killed_run_exactly(data, tmp_path):
    full, part = tmp_path / "full", tmp_path / "part"
    assert train_main(["--data", str(data), "--out", str(full), "--epochs", "2", *COMMON]) == 0
    assert train_main(["--data", str(data), "--out", str(part), "--epochs", "1", *COMMON]) == 0
    assert train_main(["--data", str(data), "--out", str(part), "--epochs", "2", "--resume", *COMMON]) == 0
    a, _ = load_checkpoint(full / "last.pt")
    b, _ = load_checkpoint(part / "last.pt")
    for (k, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items()):
        assert torch.equal(x, y), k
    assert _history(full) == [{**r, "seconds": _history(full)[i]["seconds"]} for i, r in enumerate(_history(part))]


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


def test_bad_input(tmp_path, capsys):
    with pytest.raises(SystemExit):
        train_main(["--data", str(tmp_path / "nope"), "--out", str(tmp_path / "r")])
    assert "is not a folder" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="no generator view files"):
        train_main(["--data", str(tmp_path), "--out", str(tmp_path / "r")])
    (tmp_path / "x_view_0.npz").write_bytes(b"")  # a name that matches, nothing inside
    with pytest.raises(SystemExit, match="--resume given but"):
        train_main(["--data", str(tmp_path), "--out", str(tmp_path / "r2"), "--resume"])


def test_init_fine_tunes_from_a_checkpoint_and_rejects_a_misfit(data, tmp_path):
    base = tmp_path / "base"
    assert train_main(["--data", str(data), "--out", str(base), "--epochs", "1", *COMMON]) == 0
    ft = tmp_path / "ft"
    assert train_main(["--data", str(data), "--out", str(ft), "--epochs", "1", "--init", str(base / "last.pt"), *COMMON]) == 0
    assert _history(ft)[0]["total"] < _history(base)[0]["total"]  # it starts from the trained weights
    # another variant takes the backbone and keeps its own heads fresh
    ds = tmp_path / "ds"
    assert train_main(["--data", str(data), "--out", str(ds), "--epochs", "1", "--variant", "direct_single",
                       "--init", str(base / "last.pt"), "--max-steps", "1", *COMMON]) == 0
    src = load_checkpoint(base / "last.pt")[0].state_dict()
    got = load_checkpoint(ds / "last.pt")[0].state_dict()
    assert "rn.cls.1.weight" not in got and got["grn.reg.1.weight"].shape != src["grn.reg.1.weight"].shape
    with pytest.raises(SystemExit, match="does not fit this model"):  # another preset: nothing of the backbone fits
        train_main(["--data", str(data), "--out", str(tmp_path / "bad"), "--epochs", "1", "--init", str(base / "last.pt"),
                    *COMMON, "--preset", "paper", "--points", "8192"])


def test_save_every_writes_intermediate_weights(data, tmp_path):
    run = tmp_path / "run"
    assert train_main(["--data", str(data), "--out", str(run), "--epochs", "1", "--save-every", "1", *COMMON]) == 0
    steps = sorted(run.glob("epoch_000_step_*.pt"))
    assert [p.name for p in steps] == ["epoch_000_step_00001.pt", "epoch_000_step_00002.pt"]  # 4 views / batch 2
    (a, _), (b, meta) = (load_checkpoint(p) for p in steps)
    a, b = a.state_dict(), b.state_dict()
    assert any(not torch.equal(a[k], b[k]) for k in a)  # weights after step 1 differ from those after step 2
    assert meta["views_seen"] == 4 and meta["step"] == 2 and meta["args"]["save_every"] == 1


def test_loss_curve_has_a_written_legend():
    from regnet.train import curve_image

    img = curve_image({"total": [3.0, 2.0, 1.0], "refine": [1.0, 0.8, 0.5]})
    W = img.shape[1]
    for k in range(2):  # black letters right of each swatch, nothing right of a third (absent) entry
        box = img[9 + 14 * k : 19 + 14 * k, W - 104 : W - 50]
        assert (box.sum(-1) == 0).sum() >= 20
    assert (img[9 + 28 : 19 + 28, W - 104 : W - 50].sum(-1) == 0).sum() == 0


def test_views_carry_the_complete_scene_cloud_for_the_collision_label(data, tmp_path):
    import numpy as np

    from regnet.data import ViewDataset, view_files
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


def test_several_data_folders_train_together_and_must_share_a_gripper(data, tmp_path):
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
    with pytest.raises(SystemExit, match="different grippers"):
        train_main(["--data", str(data), str(other), "--out", str(tmp_path / "bad"), "--epochs", "1", *COMMON])
