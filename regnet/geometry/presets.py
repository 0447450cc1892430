"""Named grippers: REGNet's box hand and real hands, each a :class:`~regnet.geometry.gripper.GripperConfig`.

``--gripper NAME`` (``regnet-infer``, ``regnet-serve``, ``python -m datagen``, ``benchmarks.clutter``) takes one
of :data:`GRIPPER_PRESETS`' names, or a JSON file of ``GripperConfig`` fields, optionally on top of a preset
(``{"preset": "panda", "grip_force": 40}``): :func:`gripper_from_spec`.

Where each number comes from is stated beside it (:attr:`GripperPreset.sources`) and in docs/grippers.md. The
makers' datasheets give the opening and the grip force; the pad and body dimensions are estimates from the
makers' published models and drawings (a few millimetres either way), marked so: measure your own hand and
give a JSON file where it matters. Every hand is modelled as boxes in the grasp frame (:mod:`.gripper`):
fingers, a palm in front of the housing, the housing, and a stub of the arm's wrist behind it.

A network is trained for one gripper (its checkpoint stores it). Detection with another hand re-checks every
proposal with that hand; :func:`weights_gripper_problem` says where the two differ too much for the
weights' proposals to fit the other hand (a different opening or finger length), unless the user asks for it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Mapping

from ..core.inputs import InputError

if TYPE_CHECKING:
    from .gripper import GripperConfig

__all__ = ["GRIPPER_PRESETS", "GripperMismatch", "GripperPreset", "describe", "gripper_from_spec", "gripper_name", "presets_json",
           "shipped_weights_for", "weights_gripper_problem"]

_FRANKA = "Franka Emika, Panda datasheet and product manual, 'Franka Hand' technical data"
_FRANKA_URDF = "franka_description URDF (hand.urdf.xacro: finger joints at z = 0.0584 m from the hand flange)"
_ROBOTIQ = "Robotiq, 2F-85 & 2F-140 Instruction Manual, section 6 'Specifications'"
_ESTIMATE = "estimate from the maker's published model and drawings, +-5 mm: not a datasheet figure"


@dataclass(frozen=True)
class GripperPreset:
    """One named hand: what it is, its fields (the others are ``GripperConfig``'s defaults) and the source of
    each. Plain data: the command lines list the names without importing numpy."""

    title: str
    fields: Mapping[str, float] = field(default_factory=dict)
    sources: Mapping[str, str] = field(default_factory=dict)

    @property
    def config(self) -> "GripperConfig":
        """The hand as a :class:`~regnet.geometry.gripper.GripperConfig`."""
        from .gripper import GripperConfig

        return GripperConfig(**self.fields)


def _preset(title: str, **fields_and_sources: tuple[float, str]) -> GripperPreset:
    return GripperPreset(title, {k: v for k, (v, _) in fields_and_sources.items()},
                         {k: src for k, (_, src) in fields_and_sources.items()})


GRIPPER_PRESETS: dict[str, GripperPreset] = {
    "regnet": GripperPreset(
        "REGNet's idealised box hand (the paper's and the shipped weights'): no body behind the palm", {},
        {"width": "REGNet official code (train.py, eval_score/configs/config.py)", "depth": "same",
         "finger_thickness": "same", "height": "same", "palm_depth": "same (BOTTOM_LENGTH)",
         "grip_force": "VGN / GIGA simulations: 20 N"}),
    "regnet-wrist": _preset(
        "REGNet's box hand on a wrist: the same fingers and palm with a housing and a wrist stub behind them (what "
        "a real hand on an arm cannot do: lie flat on the table)",
        width=(0.08, "REGNet"), depth=(0.06, "REGNet"), finger_thickness=(0.01, "REGNet"), height=(0.01, "REGNet"),
        palm_depth=(0.06, "REGNet"),
        housing_depth=(0.05, "a housing the palm's width, 6 cm thick (the Franka Hand's thickness): illustrative"),
        housing_width=(0.10, "the palm's outer width"), housing_height=(0.06, "as the Franka Hand's housing"),
        wrist_length=(0.10, "a 9 cm wrist stub, 10 cm long: illustrative"), wrist_radius=(0.045, "same"),
        grip_force=(20.0, "VGN / GIGA simulations: 20 N")),
    "panda": _preset(
        "Franka Emika Panda / FR3 hand (Franka Hand) with its standard fingers",
        width=(0.08, f"{_FRANKA}: travel 80 mm"),
        depth=(0.0538, f"finger mesh extent, 112.2 mm from the flange, less the finger mount at 58.4 mm ({_FRANKA_URDF})"),
        finger_thickness=(0.012, _ESTIMATE), height=(0.02, _ESTIMATE),
        palm_depth=(0.01, "the finger carriage in front of the housing: " + _ESTIMATE),
        housing_depth=(0.0484, f"58.4 mm flange to finger mount ({_FRANKA_URDF}) less the palm"),
        housing_width=(0.204, _ESTIMATE), housing_height=(0.063, _ESTIMATE),
        wrist_length=(0.10, "the arm's link 7 and flange behind the hand: " + _ESTIMATE), wrist_radius=(0.045, _ESTIMATE),
        grip_force=(70.0, f"{_FRANKA}: continuous force 70 N (maximum 140 N)")),
    "robotiq-2f85": _preset(
        "Robotiq 2F-85 adaptive gripper, parallel mode (fingertips kept parallel), standard pads",
        width=(0.085, f"{_ROBOTIQ}: stroke 85 mm"),
        depth=(0.055, "finger length from the palm to the pad tips: " + _ESTIMATE),
        finger_thickness=(0.01, _ESTIMATE), height=(0.022, "pad width: " + _ESTIMATE),
        palm_depth=(0.01, _ESTIMATE), housing_depth=(0.10, _ESTIMATE), housing_width=(0.09, _ESTIMATE),
        housing_height=(0.065, _ESTIMATE),
        wrist_length=(0.10, "a UR-size wrist behind the coupling: " + _ESTIMATE), wrist_radius=(0.04, _ESTIMATE),
        grip_force=(70.0, f"a force setting; {_ROBOTIQ}: grip force 20 to 235 N")),
    "robotiq-2f140": _preset(
        "Robotiq 2F-140 adaptive gripper, parallel mode, standard pads",
        width=(0.14, f"{_ROBOTIQ}: stroke 140 mm"),
        depth=(0.065, "finger length from the palm to the pad tips: " + _ESTIMATE),
        finger_thickness=(0.01, _ESTIMATE), height=(0.027, "pad width: " + _ESTIMATE),
        palm_depth=(0.01, _ESTIMATE), housing_depth=(0.12, _ESTIMATE), housing_width=(0.10, _ESTIMATE),
        housing_height=(0.065, _ESTIMATE),
        wrist_length=(0.10, "a UR-size wrist behind the coupling: " + _ESTIMATE), wrist_radius=(0.04, _ESTIMATE),
        grip_force=(70.0, f"a force setting; {_ROBOTIQ}: grip force 10 to 125 N")),
}
"""The named hands of ``--gripper``: name -> :class:`GripperPreset` (``regnet`` is ``GripperConfig()``)."""

#: How far a hand's opening and finger length may be from the weights' for their proposals to fit it, as
#: ratios (a 14 cm opening on 8 cm weights proposes grasps sized for 8 cm: retrain for it, or ask for it).
_MAX_RATIO = {"width": 1.25, "depth": 1.5}


class GripperMismatch(InputError):
    """A hand the weights cannot serve (:func:`weights_gripper_problem`): ``str()`` is ``"gripper: <reason>"``;
    a command names its flag with :attr:`reason` (``--gripper panda: <reason>``)."""

    def __init__(self, reason: str):
        super().__init__(f"gripper: {reason}")
        self.reason = reason


def gripper_from_spec(spec: str | Mapping, flag: str = "--gripper") -> "GripperConfig":
    """The gripper a ``--gripper`` value names: a preset name (:data:`GRIPPER_PRESETS`), a JSON file (at most
    1 MiB) of :class:`GripperConfig` fields, or such a mapping; a ``"preset"`` key puts the other fields on
    top of that preset. Raises :class:`~regnet.core.inputs.InputError` naming ``flag`` and what is wrong."""
    from ..core.inputs import read_json
    from .gripper import GripperConfig

    if isinstance(spec, str) and spec in GRIPPER_PRESETS:
        return GRIPPER_PRESETS[spec].config
    if isinstance(spec, str):
        looks_like_a_path = "/" in spec or "\\" in spec or Path(spec).suffix != ""
        if not looks_like_a_path and not Path(spec).exists():
            raise InputError(f"{flag} {spec}: not a preset ({', '.join(GRIPPER_PRESETS)}) nor a file")
        data, where = read_json(spec, flag), f"{flag} {spec}"
    else:
        data, where = spec, flag
    if not isinstance(data, Mapping):
        raise InputError(f"{where}: a gripper is a JSON object of GripperConfig fields, got {type(data).__name__}")
    data = dict(data)
    base = data.pop("preset", None)
    if base is not None and base not in GRIPPER_PRESETS:
        raise InputError(f"{where}: preset {base!r} is not one of {', '.join(GRIPPER_PRESETS)}")
    try:
        g = GripperConfig.from_dict({**(GRIPPER_PRESETS[base].config.to_dict() if base else {}), **data})
    except (TypeError, ValueError) as e:
        raise InputError(f"{where}: {e}") from None
    problem = g.grasp_problem()
    if problem:
        raise InputError(f"{where}: {problem}")
    return g


def gripper_name(gripper: "GripperConfig") -> str | None:
    """The preset name of ``gripper``, or None where it is none of them."""
    return next((name for name, p in GRIPPER_PRESETS.items() if p.config == gripper), None)


def shipped_weights_for(gripper: "GripperConfig | None") -> Path:
    """The shipped weights for ``gripper`` (None: REGNet's hand): those fine-tuned for its preset where they are
    shipped (:data:`~regnet.core.defaults.HAND_WEIGHTS`; the preset exactly), else the default weights."""
    from ..core.defaults import default_weights

    return default_weights(None if gripper is None else gripper_name(gripper))


def weights_gripper_problem(trained: "GripperConfig", used: "GripperConfig") -> str | None:
    """Why weights trained for ``trained`` cannot serve ``used`` without retraining, or None: an opening or
    a finger length more than :data:`_MAX_RATIO` away (the network proposes grasps sized for its own hand; the
    re-check with ``used`` then refuses most of them or keeps ones that do not fit)."""
    for name, ratio in _MAX_RATIO.items():
        a, b = getattr(trained, name), getattr(used, name)
        if max(a, b) / min(a, b) > ratio:
            what = "opening" if name == "width" else "finger length"
            return (f"its {what} {b * 100:.1f} cm is too far from the {a * 100:.1f} cm the weights were trained for "
                    f"(more than x{ratio:g}): retrain for this hand (docs/grippers.md), or give --any-gripper to use "
                    "these weights anyway")
    return None


def describe(gripper: "GripperConfig") -> dict:
    """The JSON of an output's gripper: its fields and, where it is one, its preset name."""
    return {"preset": gripper_name(gripper), **gripper.to_dict()}


# the presets are data: a JSON dump of them is what docs/grippers.md's table shows
def presets_json() -> str:
    """Every preset's fields and sources as JSON (``python -m regnet.geometry.presets``)."""
    return json.dumps({n: {"title": p.title, "config": p.config.to_dict(), "sources": dict(p.sources)}
                       for n, p in GRIPPER_PRESETS.items()}, indent=1)


if __name__ == "__main__":
    import os
    import sys

    try:
        print(presets_json(), flush=True)
    except BrokenPipeError:  # `... | head`: the reader left; no traceback
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        sys.exit(0)
