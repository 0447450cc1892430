"""The figures the README and the model card quote from ``benchmarks/results/*.json`` are the JSON's.

Each entry: (doc file, text quoted in it, JSON file under benchmarks/results, key path prefix, key (or key
path), format of the value as the doc writes it). The test checks that the doc still holds the quoted text and that the JSON's value,
formatted, is in that text; a figure re-measured or re-worded fails here until doc and JSON agree.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
README = "README.md"
CARD = "regnet/weights/MODEL_CARD.md"
SIMULATION = "docs/simulation.md"
SHIP = "REGNet (xyz_only) runs/ft_real3_ship.pt"  # the shipped weights' row of the evaluation JSONs


def pct1(v: float) -> str:
    return f"{100 * v:.1f}%"


def pc1(v: float) -> str:
    """A figure that is already a percentage (the clutter summaries)."""
    return f"{v:.1f}%"


def n1(v: float) -> str:
    """A percentage quoted without its sign (the README's "pile 78.2 / 82.1")."""
    return f"{v:.1f}"


def pct2(v: float) -> str:
    return f"{100 * v:.2f}%"


def f3(v: float) -> str:
    return f"{v:.3f}"


def f4(v: float) -> str:
    return f"{v:.4f}"


def ms2(v: float) -> str:
    return f"{v:.2f} ms"


def ms0(v: float) -> str:
    return f"{v:.0f} ms"


_NOVEL = ("eval_novel.json", ("methods", SHIP))
_REAL = ("eval_novel_real.json", ("methods", SHIP))
_PLANE = ("eval_novel_table_plane.json", ("methods", "REGNet (xyz_only)"))  # the default weights: unnamed
_DROP = ("eval_novel_drop_failed.json", ("methods", "REGNet (xyz_only)"))

FIGURES = [
    # README's status table
    (README, "81.2% collision-free", "eval_novel_phys1.json", (), ("collision_free_ratio",), pct1),
    (README, "75.4% held, 87.6% of objects removed", "clutter/phys1_novel_paper_holdnet_floor/summary.json", (), ("success_rate",), pc1),
    (README, "75.4% held, 87.6% of objects removed", "clutter/phys1_novel_paper_holdnet_floor/summary.json", (), ("completion_rate",), pc1),
    (README, "93.7% of the holdable ones", "clutter/phys1_novel_paper_holdnet_floor/summary.json", (), ("holdable", "completion_rate"), pc1),
    (README, "(without HoldNet 78.2 / 82.1, 81.2 / 87.6", "clutter/phys1_novel_vgn_pile/summary.json", (), ("success_rate",), n1),
    (README, "(without HoldNet 78.2 / 82.1, 81.2 / 87.6", "clutter/phys1_novel_vgn_pile/summary.json", (), ("completion_rate",), n1),
    (README, "(without HoldNet 78.2 / 82.1, 81.2 / 87.6", "clutter/phys1_novel_vgn_packed/summary.json", (), ("success_rate",), n1),
    (README, "(without HoldNet 78.2 / 82.1, 81.2 / 87.6", "clutter/phys1_novel_vgn_packed/summary.json", (), ("completion_rate",), n1),
    (README, "pile 83.6 / 80.5, packed 87.1 / 85.4", "clutter/phys1_novel_vgn_packed_holdnet_floor/summary.json", (), ("success_rate",), n1),
    (README, "pile 83.6 / 80.5, packed 87.1 / 85.4", "clutter/phys1_novel_vgn_packed_holdnet_floor/summary.json", (), ("completion_rate",), n1),
    (README, "baseline 65.8 / 49.4, 67.2 / 48.2)", "clutter/baseline_novel_vgn_pile/summary.json", (), ("success_rate",), n1),
    (README, "baseline 65.8 / 49.4, 67.2 / 48.2)", "clutter/baseline_novel_vgn_packed/summary.json", (), ("completion_rate",), n1),
    (README, "pile 83.6 / 80.5, packed 87.1 / 85.4", "clutter/phys1_novel_vgn_pile_holdnet_floor/summary.json", (), ("success_rate",), n1),
    (README, "pile 83.6 / 80.5, packed 87.1 / 85.4", "clutter/phys1_novel_vgn_pile_holdnet_floor/summary.json", (), ("completion_rate",), n1),
    (README, "(21 declined; without HoldNet 85.6% / 83.0%)", "clutter/phys1_novel_single_d415/summary.json", (), ("success_rate",), pc1),
    (README, "89.9% of first grasps held, 71.0% of objects removed", "clutter/phys1_novel_single_d415_holdnet_floor/summary.json", (), ("success_rate",), pc1),
    (README, "89.9% of first grasps held, 71.0% of objects removed", "clutter/phys1_novel_single_d415_holdnet_floor/summary.json", (), ("completion_rate",), pc1),
    (README, "`--no-hold-model`: the selection's order) | 67.8% / 91.2% / 97.1%", "clutter/phys1_novel_paper/summary.json", (), ("success_rate",), pc1),
    (README, "72.3% / 87.8% (without HoldNet 59.8% / 90.4%)", "clutter/phys1_val_paper_holdnet_floor/summary.json", (), ("success_rate",), pc1),
    (README, "72.3% / 87.8% (without HoldNet 59.8% / 90.4%)", "clutter/phys1_val_paper/summary.json", (), ("success_rate",), pc1),
    (README, "antipodal 0.616 (previous", "eval_novel_phys1.json", (), ("antipodal_score",), f3),
    # real hands (docs/simulation.md, issue #34)
    (README, "Franka Panda 66.9% held / 92.4% removed", "clutter/phys1_novel_paper_panda/summary.json", (), ("success_rate",), pc1),
    (README, "Franka Panda 66.9% held / 92.4% removed", "clutter/phys1_novel_paper_panda/summary.json", (), ("completion_rate",), pc1),
    (README, "2F-85 86.8 / 90.2", "clutter/phys1_novel_vgn_packed_robotiq_2f85/summary.json", (), ("success_rate",), n1),
    (README, "2F-85 86.8 / 90.2", "clutter/phys1_novel_vgn_packed_robotiq_2f85/summary.json", (), ("completion_rate",), n1),
    (README, "Panda 85.9 / 89.7", "clutter/phys1_novel_vgn_packed_panda/summary.json", (), ("success_rate",), n1),
    (README, "Robotiq 2F-85 69.0% / 92.1%", "clutter/phys1_novel_paper_robotiq_2f85/summary.json", (), ("success_rate",), pc1),
    # the Panda's own weights (docs/grippers.md, issue #34 item 3)
    (README, "66.0% held / 91.9% removed (before", "clutter/panda1_novel_paper/summary.json", (), ("success_rate",), pc1),
    (README, "66.0% held / 91.9% removed (before", "clutter/panda1_novel_paper/summary.json", (), ("completion_rate",), pc1),
    (README, "72.5% / 93.5% (before 67.6% / 92.1%)", "clutter/panda1_val_paper/summary.json", (), ("success_rate",), pc1),
    (README, "72.5% / 93.5% (before 67.6% / 92.1%)", "clutter/panda1_val_paper/summary.json", (), ("completion_rate",), pc1),
    (README, "72.5% / 93.5% (before 67.6% / 92.1%)", "clutter/phys1_val_paper_panda/summary.json", (), ("success_rate",), pc1),
    (README, "VGN packed 85.9 / 89.9 (before 85.9 / 89.7)", "clutter/panda1_novel_vgn_packed/summary.json", (), ("success_rate",), n1),
    (README, "VGN packed 85.9 / 89.9 (before 85.9 / 89.7)", "clutter/panda1_novel_vgn_packed/summary.json", (), ("completion_rate",), n1),
    (CARD, "66.0% / 91.9% against 66.9%", "clutter/panda1_novel_paper/summary.json", (), ("success_rate",), pc1),
    (SIMULATION, "| 50 | 614 | **66.9** | 92.4 |", "clutter/phys1_novel_paper_panda/summary.json", (), ("success_rate",), n1),
    (SIMULATION, "| 50 | 614 | **66.9** | 92.4 |", "clutter/phys1_novel_paper_panda/summary.json", (), ("completion_rate",), n1),
    (SIMULATION, "| 50 | 620 | **66.3** | 92.4 |", "clutter/phys1_novel_paper_regnet_wrist/summary.json", (), ("success_rate",), n1),
    (README, "the default detector's first grasp 91.9% mesh-collision-free and antipodal", "eval_novel_holdnet.json",
     ("methods", "REGNet (xyz_only)"), ("top1_success",), pct1),
    (README, "(94.4% without HoldNet)", "eval_novel_phys1.json", ("methods", "REGNet (xyz_only) regnet/weights/regnet_small.pt"),
     ("top1_success",), pct1),
    (CARD, "mesh-collision-free (87.8%)", "eval_novel_phys1.json", ("methods", "REGNet (xyz_only) regnet/weights/regnet_small.pt"),
     ("returned_mesh_collision_free",), pct1),
    (CARD, "89.4% of all returned grasps are\nmesh-collision-free", "eval_novel_holdnet.json", ("methods", "REGNet (xyz_only)"),
     ("returned_mesh_collision_free",), pct1),
    (CARD, "collision-free ratio **81.16%**", "eval_novel_phys1.json", (), ("collision_free_ratio",), pct2),
    (README, "462 ms per cloud of 25,600 points", "timing_paper.json", (), (1, "total_ms"), ms0),
    (README, "5.04 ms (2.1x faster than fpsample)", "kernels.json", (), ("rows", 1, "regnet_ms"), ms2),
    # the model card
    # the previous weights' paragraph (eval_novel*.json are their runs: the current weights' are not measured yet)
    (CARD, "on novel objects 83.9%\ncollision-free / antipodal 0.615", "eval_novel.json", (), ("collision_free_ratio",), pct1),
    (CARD, "on novel objects 83.9%\ncollision-free / antipodal 0.615", "eval_novel.json", (), ("antipodal_score",), f3),
    (CARD, "collision-free in 98.1% of views", *_NOVEL, "top1_scene_collision_free", pct1),
    (CARD, "a success in 93.1%", *_NOVEL, "top1_success", pct1),
    (CARD, "| **83.94%** |", *_NOVEL, "collision_free_ratio", pct2),
    (CARD, "| **0.6154** |", *_NOVEL, "antipodal_score", f4),
    (CARD, "| **79.89%** |", *_NOVEL, "mesh_collision_free_ratio", pct2),
    (CARD, "| **79.89%** | 98.1% |", *_NOVEL, "top1_scene_collision_free", pct1),
    (CARD, "| 98.1% | 95.6% | 93.1% |", *_NOVEL, "top1_mesh_collision_free", pct1),
    (CARD, "| 95.6% | 93.1% | 90.4% |", *_NOVEL, "top5_success", pct1),
    (CARD, "87.7% / 0.688 (simple)", *_NOVEL, ("per_scene_type", "simple", "collision_free_ratio"), pct1),
    (CARD, "87.7% / 0.688 (simple)", *_NOVEL, ("per_scene_type", "simple", "antipodal_score"), f3),
    (CARD, "84.6% / 0.614 (semi-dense)", *_NOVEL, ("per_scene_type", "semi-dense", "collision_free_ratio"), pct1),
    (CARD, "84.6% / 0.614 (semi-dense)", *_NOVEL, ("per_scene_type", "semi-dense", "antipodal_score"), f3),
    (CARD, "82.4% / 0.595 (dense)", *_NOVEL, ("per_scene_type", "dense", "collision_free_ratio"), pct1),
    (CARD, "82.4% / 0.595 (dense)", *_NOVEL, ("per_scene_type", "dense", "antipodal_score"), f3),
    (CARD, "| **85.85%** |", *_REAL, "collision_free_ratio", pct2),
    (CARD, "| **0.6428** |", *_REAL, "antipodal_score", f4),
    (CARD, "| **82.62%** |", *_REAL, "mesh_collision_free_ratio", pct2),
    (CARD, "| **82.62%** | 95.0% | 95.0% | 86.2% |", *_REAL, "top1_scene_collision_free", pct1),
    (CARD, "| **82.62%** | 95.0% | 95.0% | 86.2% |", *_REAL, "top1_mesh_collision_free", pct1),
    (CARD, "| **82.62%** | 95.0% | 95.0% | 86.2% |", *_REAL, "top1_success", pct1),
    (CARD, "86.2% on the real-preset novel split", *_REAL, "top1_success", pct1),
    (CARD, "| 98.1% | 97.5% | 95.0% | 92.1% |", *_PLANE, "top1_mesh_collision_free", pct1),
    (CARD, "| 98.1% | 97.5% | 95.0% | 92.1% |", *_PLANE, "top1_success", pct1),
    (CARD, "| 98.1% | 97.5% | 95.0% | 92.1% |", *_PLANE, "top5_success", pct1),
    (CARD, "| 98.1% | 97.5% | 95.0% | 92.0% |", *_DROP, "top1_mesh_collision_free", pct1),
    (CARD, "| 98.1% | 97.5% | 95.0% | 92.0% |", *_DROP, "top5_success", pct1),
    (CARD, "mesh-collision-free in 88.1% of cases", *_DROP, "returned_mesh_collision_free", pct1),
    (CARD, "(69.9% before failing grasps", *_PLANE, "returned_mesh_collision_free", pct1),
]


def _value(doc_json: str, prefix: tuple, key) -> float:
    value = json.loads((RESULTS / doc_json).read_text())
    for k in (*prefix, *(key if isinstance(key, tuple) else (key,))):
        value = value[k]
    return value


def _normalise(s: str) -> str:
    return " ".join(s.split())  # a quoted text may wrap across lines in the doc


@pytest.mark.parametrize("doc, quoted, doc_json, prefix, key, fmt", FIGURES,
                         ids=[f"{d}:{q}" for d, q, *_ in FIGURES])
def test_quoted_figure_equals_its_json(doc, quoted, doc_json, prefix, key, fmt):
    text = _normalise((ROOT / doc).read_text())
    assert _normalise(quoted) in text, f"{doc} no longer quotes {quoted!r}: update this table with the doc"
    value = fmt(_value(doc_json, prefix, key))
    assert value in quoted, f"{doc} quotes {quoted!r}, benchmarks/results/{doc_json} has {value}"


@pytest.mark.parametrize("doc_json", ["eval_novel.json", "eval_novel_real.json"])
def test_evaluation_json_top_level_is_the_shipped_weights(doc_json):
    """regnet.evaluate writes its first --weights' figures at the top level: here, those of the weights shipped
    when the JSON was written (regnet/weights/regnet_small.pt of commit cfb532a, the previous weights since
    2026-12-23)."""
    d = json.loads((RESULTS / doc_json).read_text())
    first = next(iter(d["methods"]))
    assert first == SHIP
    for k in ("collision_free_ratio", "antipodal_score"):
        assert d[k] == d["methods"][SHIP][k]


def test_ci_runs_the_readmes_test_command_verbatim():
    readme = (ROOT / "README.md").read_text()
    block = readme.split("## Tests", 1)[1].split("```bash", 1)[1].split("```", 1)[0]
    command = [line for line in block.strip().splitlines() if "pytest" in line]
    ci = [line for line in (ROOT / ".ci" / "run").read_text().splitlines() if "pytest" in line and not line.startswith("#")]
    assert command == ci and command[0].endswith("--slow")  # CI runs every test, slow ones included


def test_every_clutter_run_folder_is_in_the_index():
    index = (RESULTS / "clutter" / "README.md").read_text()
    folders = sorted(p.name for p in (RESULTS / "clutter").iterdir() if p.is_dir())
    missing = [f for f in folders if f"| [{f}]({f}/) |" not in index]
    assert folders and not missing, f"benchmarks/results/clutter/README.md does not list {missing}"
