"""The generator's view files, without torch: their schema, the folder's file list and manifest, the checks
of a file before it is read, and the physical labels beside a dataset.

A view file (``datagen``'s ``*_view_*.npz``) holds the observed cloud in the network's frame (``points``,
``colors`` uint8, ``object_id`` with 0 = table), the labels ``confidence`` (c_p of eq. 1) and the scene's grasp
set G (``grasp_poses`` with finger-base origins, ``grasp_scores``). The schema is defined here once
(:data:`VIEW_KEYS`, :data:`SCENE_KEYS`, :data:`FILE_FORMAT`): the generator writes it (``datagen.format``),
training reads it (:class:`regnet.model.dataset.ViewDataset`), evaluation and ``datagen.show`` check it, and
none of them needs the network to do so.
"""

from __future__ import annotations

import glob
import json
import os
import re

import numpy as np

from ..core.inputs import InputError, read_json
from ..geometry.gripper import GripperConfig
from .clouds import MAX_EXTENT
from .arrays import array_headers, load_arrays
from .labels import hold_label_lines


def view_files(root: str | os.PathLike) -> list[str]:
    """Sorted view files under ``root`` (recursively)."""
    files = sorted(glob.glob(os.path.join(os.fspath(root), "**", "*_view_*.npz"), recursive=True))
    return [f for f in files if not os.path.basename(f).startswith(".")]


def dataset_gripper(root: str | os.PathLike) -> GripperConfig | None:
    """The GripperConfig stored in the dataset's manifest, if any."""
    m = os.path.join(os.fspath(root), "manifest.json")
    if not os.path.exists(m):
        return None
    g = read_manifest(root).get("gripper")
    try:
        return GripperConfig.from_dict(g) if g else None
    except (TypeError, ValueError, KeyError) as e:
        raise InputError(f"{m}: its 'gripper' is not a valid GripperConfig ({e})") from None


MANIFEST_MAX_BYTES = 16 << 20
"""A generator's ``manifest.json`` holds at most this many bytes (16 MiB; the generator writes ~10 KiB)."""

VIEW_NAME = re.compile(r"scene_(\d+)_view_(\d+)\.npz$")


def check_manifest(root: str | os.PathLike, files: list[str]) -> None:
    """Checks the counts of ``root``'s manifest against the view files found in ``root`` itself
    (``files``, as :func:`view_files` lists them): ``scenes`` and ``views`` counts >= 1, and the folder holds
    every view of every scene it declares and no scene or view beyond them. No manifest: nothing to check.
    Raises :class:`~regnet.core.inputs.InputError` naming the manifest and what disagrees."""
    m = read_manifest(root)
    if not m:
        return
    name = os.path.join(os.fspath(root), "manifest.json")
    counts = {}
    for key in ("scenes", "views"):
        v = m.get(key)
        if v is None:
            continue
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise InputError(f"{name}: its '{key}' is {json.dumps(v)[:40]}, not a count >= 1")
        counts[key] = v
    here = os.path.abspath(os.fspath(root))
    seen: dict[int, set[int]] = {}
    for f in files:
        match = VIEW_NAME.match(os.path.basename(f))
        if match and os.path.dirname(os.path.abspath(f)) == here:
            seen.setdefault(int(match[1]), set()).add(int(match[2]))
    if "scenes" in counts:
        n = counts["scenes"]
        beyond = sorted(i for i in seen if i >= n)
        if beyond:
            raise InputError(f"{name}: declares {n:,} scenes (0..{n - 1}) but {root} holds scene {beyond[0]} "
                             "(views of another run?)")
        if len(seen) < n:
            missing = next(i for i in range(n) if i not in seen)
            raise InputError(f"{name}: declares {n:,} scenes but {root} holds views of {len(seen):,} (scene {missing} "
                             "has none): an unfinished run? run the same regnet-datagen command again to finish it")
    if "views" in counts:
        v = counts["views"]
        for i, ks in sorted(seen.items()):
            if max(ks) >= v or len(ks) < v:
                raise InputError(f"{name}: declares {v} views per scene but scene {i} in {root} has views "
                                 f"{', '.join(map(str, sorted(ks)))}")


def read_manifest(root: str | os.PathLike) -> dict:
    """The dataset's ``manifest.json`` as a dict (``{}`` when there is none); a damaged one raises
    :class:`~regnet.core.inputs.InputError` naming it."""
    m = os.path.join(os.fspath(root), "manifest.json")
    if not os.path.exists(m):
        return {}
    try:
        data = read_json(m, max_bytes=MANIFEST_MAX_BYTES, max_depth=64, what="generator manifest")
    except InputError as e:
        raise InputError(f"{str(e).replace('not valid JSON', 'not a readable generator manifest')}") from None
    if not isinstance(data, dict):
        raise InputError(f"{m}: not a generator manifest (a JSON {type(data).__name__}, not an object)")
    return data


# --------------------------------------------------------------------------- the generator's file format
# The one definition of the view and scene files: ``datagen`` writes it into every
# ``manifest.json`` (``datagen.format`` re-exports it) and the checks below read their
# shapes from it.

#: The frame of every array (the frame the network consumes).
FRAME_NOTE = (
    "world = network frame: gravity along -z, table top is the plane z = 0, x/y centred on the table, metres; "
    "grasp poses are T_world_grasp with columns approach x, closing y, z = x cross y, origin at the finger base "
    "(regnet.geometry convention); camera poses are T_world_camera with OpenCV axes (x right, y down, z forward)"
)

#: View file ``scene_XXXXX_view_K.npz``: key -> (dtype, shape, unit / meaning).
VIEW_KEYS: dict[str, tuple[str, str, str]] = {
    "points": ("float32", "(N, 3)", "noisy single-view points, world frame, metres, cropped to the workspace"),
    "colors": ("uint8", "(N, 3)", "rgb 0..255 (divide by 255 for [0, 1]): object colour or table colour, shading and noise"),
    "object_id": ("int16", "(N,)", "0 = table, k = k-th object of the scene file (object_names[k-1]), -1 = bin wall, -2 = distractor"),
    "confidence": ("float16", "(N,)", "point grasp confidence c_p = tanh(sum_g max(0, 1 - |p - c_g| / 0.02)), in [0, 1)"),
    "grasp_poses": ("float32", "(G, 4, 4)", "T_world_grasp of the collision-free grasp set G (scene-wide, same in every view)"),
    "grasp_closing_centers": ("float32", "(G, 3)", "closing-area centres c_g = origin + approach * depth / 2, metres (c_p is measured from these; files of generator version 1.1.0 and older call it grasp_centers)"),
    "grasp_scores": ("float32", "(G,)", "antipodal score s = cos(a_i) cos(a_j), in [0, 1]"),
    "grasp_object_id": ("int16", "(G,)", "object id (>= 1) of the gripped object"),
    "camera_pose": ("float32", "(4, 4)", "T_world_camera, OpenCV axes"),
    "camera_intrinsics": ("float32", "(3, 3)", "pinhole K of the view's camera model, pixels"),
    "scene_file": ("<U", "()", "file name of the scene file in the same folder"),
    "scene_index": ("int32", "()", "scene index"),
    "view_index": ("int32", "()", "view index k"),
}

#: Scene file ``scene_XXXXX.npz``.
SCENE_KEYS: dict[str, tuple[str, str, str]] = {
    "scene_points": ("float32", "(M, 3)", "complete scene cloud sampled from the meshes (objects, table top in the workspace, "
                     "bin walls and distractors within 0.1 m of it), metres"),
    "scene_normals": ("float32", "(M, 3)", "exact unit outward face normals of scene_points"),
    "scene_object_id": ("int16", "(M,)", "0 = table, k = object k, -1 = bin wall, -2 = distractor"),
    "object_names": ("<U", "(K,)", "object names, id k = object_names[k-1]"),
    "object_poses": ("float32", "(K, 4, 4)", "T_world_object (object frame = cleaned mesh frame, origin at its centre of mass)"),
    "object_colors": ("float32", "(K + 1, 3)", "base rgb in [0, 1]; row 0 = table"),
    "camera_poses": ("float32", "(V, 4, 4)", "T_world_camera of every view"),
    "camera_models": ("<U", "(V,)", "camera model of every view (datagen.config.CAMERAS)"),
    "table_half": ("float32", "(2,)", "half sides (x, y) of the table top, metres"),
    "obstacle_kind": ("int8", "(B,)", "bin walls and distractors: 0 = box, 1 = upright cylinder"),
    "obstacle_size": ("float32", "(B, 3)", "box: full extents in its frame; cylinder: (radius, radius, height), metres"),
    "obstacle_pose": ("float32", "(B, 4, 4)", "T_world_body, origin at the body's centre"),
    "obstacle_id": ("int16", "(B,)", "-1 = bin wall, -2 = distractor (the ids of their points)"),
    "obstacle_colors": ("float32", "(B, 3)", "base rgb in [0, 1]"),
    "scene_index": ("int32", "()", "scene index"),
    "scene_type": ("<U", "()", "scene type"),
    "settled": ("bool", "()", "the drop passed the rest test before the time cap"),
    "dropped_objects": ("int32", "()", "objects dropped (K of them stayed on the table)"),
}

#: Scene-file keys written only by some settings (generator 1.3.0 and newer).
OPTIONAL_SCENE_KEYS: dict[str, tuple[str, str, str]] = {
    "camera_far_cuts": ("float32", "(V,)", "far depth cut of every view, metres of camera z (inf = none); only with a "
                        "placement whose far_cut_probability > 0 (e.g. any)"),
}

FILE_FORMAT = {
    "view": {k: {"dtype": d, "shape": s, "meaning": m} for k, (d, s, m) in VIEW_KEYS.items()},
    "scene": {k: {"dtype": d, "shape": s, "meaning": m} for k, (d, s, m) in SCENE_KEYS.items()},
    "scene_optional": {k: {"dtype": d, "shape": s, "meaning": m} for k, (d, s, m) in OPTIONAL_SCENE_KEYS.items()},
    "loading": "numpy.load(path, allow_pickle=False); uncompressed zip (ZIP_STORED) with fixed timestamps",
}


def _shape(text: str) -> tuple:
    """``"(N, 3)"`` -> ``("N", 3)``: the shape column of :data:`VIEW_KEYS` / :data:`SCENE_KEYS`."""
    dims = [d.strip() for d in text.strip("()").split(",") if d.strip()]
    return tuple(int(d) if d.isdigit() else d for d in dims)


VIEW_ARRAYS = {k: _shape(VIEW_KEYS[k][1]) for k in
               ("points", "colors", "object_id", "confidence", "grasp_poses", "grasp_scores")}
"""The arrays a view file needs for training and evaluation: name -> shape (letters: sizes that must agree)."""
SCENE_ARRAYS = {k: _shape(SCENE_KEYS[k][1]) for k in ("scene_points", "scene_normals")}
"""The arrays of the scene file a view names in ``scene_file`` (the complete cloud and its normals)."""
CAMERA_ARRAYS = {k: _shape(VIEW_KEYS[k][1]) for k in ("camera_pose", "camera_intrinsics")}
"""The view's camera (T_world_camera and the pinhole matrix), needed to draw it (``camera=True``)."""
FINITE_ARRAYS = ("points", "confidence", "grasp_poses", "grasp_scores")
"""View arrays decoded by :func:`check_view_file` to check that they hold no NaN or inf."""


def _check_shapes(path: str, heads: dict, spec: dict[str, tuple]) -> dict[str, int]:
    """Checks the headers ``heads`` against ``spec``; returns the sizes its letters stand for."""
    sizes: dict[str, int] = {}
    for name, want in spec.items():
        if name not in heads:
            raise InputError(f"{path}: not a generator view file: no '{name}' array (it has {', '.join(sorted(heads)) or 'none'})")
        shape, dtype = heads[name]
        if dtype.kind not in "fiu":
            raise InputError(f"{path}: '{name}' holds {dtype} values, not real numbers")
        if len(shape) != len(want) or any(isinstance(w, int) and s != w for s, w in zip(shape, want)):
            raise InputError(f"{path}: '{name}' has shape {shape}, expected ({', '.join(map(str, want))})")
        for s, w in zip(shape, want):
            if isinstance(w, str) and sizes.setdefault(w, s) != s:
                raise InputError(f"{path}: '{name}' has {s} rows where the file's other arrays have {sizes[w]}")
    return sizes


def check_view_file(path: str | os.PathLike, need_scene: bool = False, camera: bool = False) -> None:
    """Checks one view file before training or evaluation reads it: a complete ``.npz`` (every array's
    header against its stored size), the arrays of :data:`VIEW_ARRAYS` with agreeing shapes and at
    least one point, no NaN or inf in :data:`FINITE_ARRAYS`, and the scene file it names (required when
    ``need_scene``; training only drops the collision label without one), and with ``camera`` the
    arrays of :data:`CAMERA_ARRAYS` (to draw the view). About 4 ms per generator view. Raises
    :class:`~regnet.core.inputs.InputError` naming the file and what is wrong."""
    path = os.fspath(path)
    heads = array_headers(path)
    if _check_shapes(path, heads, {**VIEW_ARRAYS, **(CAMERA_ARRAYS if camera else {})})["N"] == 0:
        raise InputError(f"{path}: the view holds no points")
    arrays = load_arrays(path, FINITE_ARRAYS + ("scene_file",), heads)
    for name in FINITE_ARRAYS:
        if not np.isfinite(arrays[name]).all():
            raise InputError(f"{path}: '{name}' holds NaN or inf")
    span = float(np.ptp(arrays["points"], axis=0).max())
    if span > MAX_EXTENT:
        raise InputError(f"{path}: its points span {span:.3g} m, far more than a table-top scene: a view is in "
                         "metres (millimetres?)")
    conf = arrays["confidence"]
    if conf.size and (conf.min() < 0 or conf.max() > 1):
        raise InputError(f"{path}: 'confidence' lies outside [0, 1] (min {conf.min():.3g}, max {conf.max():.3g})")
    scene = arrays.get("scene_file")
    if scene is None or scene.dtype.kind != "U" or scene.ndim != 0:
        if need_scene:
            raise InputError(f"{path}: names no scene file ('scene_file'), which the evaluation needs")
        return
    sf = os.path.join(os.path.dirname(path), str(scene))
    if not os.path.exists(sf):
        if need_scene:
            raise InputError(f"{path}: its scene file {sf} is missing")
        return
    _check_shapes(sf, array_headers(sf), SCENE_ARRAYS if need_scene else {"scene_points": ("M", 3)})


def check_view_files(files: list[str], need_scene: bool = False, progress: bool = False) -> None:
    """:func:`check_view_file` for every file (a tqdm bar when ``progress``); the first bad file raises."""
    from tqdm import tqdm

    for f in tqdm(files, desc="checking views", disable=not progress or len(files) < 200, leave=False):
        check_view_file(f, need_scene)


def read_hold_labels(folder: str | os.PathLike, data: str | os.PathLike, flag: str = "--hold-labels") -> dict[int, np.ndarray]:
    """The analytic hold margins (``python -m datagen.hold_labels --method analytic``) of the generator folder
    ``data``, by scene index: ``(G,)`` float64 per scene, one per grasp of its view files. Refuses a folder of
    executed labels, of another dataset (its generator settings and seed against ``data``'s manifest) or with
    a malformed line: :class:`InputError` naming ``flag``."""
    from ..core.inputs import check_folder

    check_folder(folder, flag)
    cfg = read_json(os.path.join(os.fspath(folder), "config.json"), flag, what="labels configuration")
    if not isinstance(cfg, dict) or cfg.get("labels", {}).get("method") != "analytic":
        raise InputError(f"{flag} {folder}: not analytic hold labels (python -m datagen.hold_labels --method analytic)")
    man = read_manifest(data)
    mine = cfg.get("data", {})
    for key in ("seed", "config"):
        if json.loads(json.dumps(man.get(key))) != mine.get(key):
            raise InputError(f"{flag} {folder}: labels of another dataset than --data {data} (its '{key}' differs)")
    out = {}
    for k, d in hold_label_lines(folder).items():
        m = np.asarray(d.get("margin"), dtype=np.float64)
        if m.ndim != 1 or len(m) != d.get("grasps") or not np.isfinite(m).all() or (m < 0).any():
            raise InputError(f"{flag} {folder}: scene {k}'s margins are not {d.get('grasps')} finite numbers >= 0")
        out[k] = m
    return out


HOLD_TARGETS = ("set", "score")
"""What physical labels change in a view's ground truth (``regnet.train --hold-target``): ``set``, *G* becomes the
grasps that hold (:func:`hold_targets`' ``keep``) with their scores; ``score``, *G* stays every labelled grasp and
only the scores become the hold score (0 where it slips)."""


def hold_targets(margin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The ground truth a physical label gives (a departure from the paper, whose G is every collision-free
    grasp scored by its antipodal score): ``keep`` the grasps whose margin is above 1 (they carry their
    object's weight), scored ``1 - 1 / margin``, the share of the grip's friction left over when carrying it
    (0 at the limit, 0.5 at twice the weight, 0.9 at ten times)."""
    m = np.asarray(margin, np.float64)
    keep = m > 1.0
    return keep, np.where(keep, 1.0 - 1.0 / np.maximum(m, 1.0), 0.0).astype(np.float32)
