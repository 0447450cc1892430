"""The benchmark commands run end to end on tiny settings and report every row."""

from __future__ import annotations

import json

from benchmarks import forward, kernels, timing


def test_timing_prints_every_row(tmp_path, capsys):
    out = tmp_path / "t.json"
    assert timing.main(["--runs", "1", "--points", "2048", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    rows = json.loads(out.read_text())
    methods = [(r["method"], r["precision"]) for r in rows]
    expect = [(m, p) for m in ("REGNet (w/ RN)", "w/o RN", "direct-single (S4G-like)") for p in ("fp32", "bf16")]
    assert methods == expect + [("sample-and-evaluate (GPD family)", "fp32")]
    for r in rows:
        assert r["points"] == 2048
        assert r["total_ms"] == r["forward_ms"] + r["processing_ms"] and r["processing_ms"] > 0
        assert f"| {r['method']} | {r['precision']} | 2048 |" in text
    assert "no trained weights" in text  # said, since this run has none


def test_kernel_benchmark_small(tmp_path, capsys):
    out = tmp_path / "k.json"
    assert kernels.main(["--points", "2048", "--batch", "1", "--repeats", "1", "--no-brute", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    ops = {r["op"] for r in rows}
    assert ops == {"furthest_point_sample", "ball_query", "three_nn", "three_interpolate", "group_points",
                   "crop_closing_area", "gripper_point_counts"}
    assert all(r["regnet_ms"] > 0 for r in rows)
    assert "| furthest_point_sample |" in capsys.readouterr().out


def test_forward_benchmark_small(tmp_path):
    out = tmp_path / "f.json"
    assert forward.main(["--preset", "small", "--points", "2048", "--runs", "1", "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["gflop"] > 0 and r["forward_fp32_ms"] > 0 and r["forward_bf16_ms"] > 0
    assert 0.0 <= r["bf16_top50_agreement"] <= 1.0
