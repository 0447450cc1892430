"""Defaults the command lines state in ``--help`` before they import torch (standard library only).

:mod:`regnet.pipeline.detector` uses them and re-exports them; their home is here so that
``regnet-infer --help`` and its argument errors need no torch import.
"""

from __future__ import annotations

from pathlib import Path

WEIGHTS_DIR = Path(__file__).resolve().parents[1] / "weights"
"""The folder of the shipped weights, their HoldNets and their model card."""

DEFAULT_WEIGHTS = WEIGHTS_DIR / "regnet_small.pt"
"""The shipped weights, loaded when no path is given (for REGNet's hand; for another: :data:`HAND_WEIGHTS`)."""

HAND_WEIGHTS = {"panda": WEIGHTS_DIR / "regnet_small_panda.pt"}
"""Shipped weights fine-tuned for a hand preset (``regnet.geometry.presets``), by preset name: loaded instead of
:data:`DEFAULT_WEIGHTS` when no path is given and the hand is exactly that preset (``--gripper panda``;
docs/grippers.md, "Retraining for a hand"). Any other hand is checked on the default weights' proposals."""


def default_weights(preset: str | None = None) -> Path:
    """The shipped weights for the hand preset named ``preset`` (:data:`HAND_WEIGHTS`), else :data:`DEFAULT_WEIGHTS`."""
    return HAND_WEIGHTS.get(preset, DEFAULT_WEIGHTS)

EXAMPLE_CLOUD = Path(__file__).resolve().parents[1] / "examples" / "tabletop.ply"
"""The capture ``regnet-infer --example`` runs on: a generated tabletop (``regnet/examples/README.md``)."""

DEFAULT_VIEWS = 4
"""Network passes per crop (turned about the table normal between passes): with the shipped weights
about 0.85 s per 1280 x 720 capture on 2 cores; more views give more distinct grasps (6: ~1.0 s)."""

DEFAULT_BATCH = 32
"""Network passes (tiles x views) batched into one forward pass of the network (``--batch``)."""

MAX_VIEWS = 64
"""The most network passes per crop a command accepts (``--views``): each pass costs the network's time."""

PRECISIONS = ("auto", "fp32", "bf16")
"""The network precisions a command accepts (``--precision``; the rule is :func:`regnet.model.precision.choose_precision`)."""

DEFAULT_KEEP_THRESHOLD = 0.5
"""The default grasp-keep threshold: grasps whose score P(y=1) exceeds it are kept (the paper's 0.5; the
``--score-threshold`` of the commands). Not the point threshold c_th (``ModelConfig.point_threshold``)."""

DEFAULT_TOP_K = 1000
"""Grasps per tile kept by score before the view rule (``--top-k``, ``top_k=``)."""

DEFAULT_MIN_HOLD = 0.5
"""Where a hold model runs (by default the HoldNet beside the weights), the grasps it gives a probability of
holding below this are dropped, and an object none of whose grasps reaches it is declined (``--min-hold``; 0
keeps every grasp). Chosen on the ``val`` objects, executed in simulation (docs/simulation.md, "Chosen on
val"): 0.5 against 0.4 and no floor."""

HOLD_MODEL_AUTO = "auto"
"""The commands' default hold model: the HoldNet file beside the weights (``<stem>.holdnet.pt``) where there is
one, else none (``--hold-model FILE`` names one, ``--no-hold-model`` switches it off)."""

NMS_TRANSLATION = 0.03
"""Per-object NMS: grasps whose origins are closer than this many metres (and whose rotations differ by less
than :data:`NMS_ROTATION_DEG`) are one grasp (graspnetAPI's 3 cm)."""

NMS_ROTATION_DEG = 30.0
"""Per-object NMS: the angle, degrees, below which two close grasps are one (graspnetAPI's 30 degrees)."""
