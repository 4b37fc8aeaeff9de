"""Import labelled triangle meshes (real scans) into the :class:`House` scene format.

A scan becomes the same struct-of-arrays scene as a generated house, so every
downstream piece (MJCF, pools, rendering, navigation ground truth) runs on it:

1. **Load** the mesh with trimesh and read one label per face
   (:func:`load_labelled_mesh`). Supported label conventions:

   * PLY face property (MP3D / Gibson ``*_semantic.ply``, Replica): an instance
     field (``object_id``, ``objectid``, ``instance_id``, ``instance``) or a
     category field (``category_id``, ``category``, ``label``, ``class_id``,
     ``class``). Quads and polygons are fan-triangulated, labels follow.
   * PLY vertex property with one of the same names (ScanNet-style); a face takes
     the label most of its vertices carry.
   * Colours (HM3D ``*.semantic.glb`` with ``*.semantic.txt``; any mesh trimesh
     reads with vertex colours, face colours, a base-colour texture or per-part
     material colours): a face's colour is matched exactly against the hex column
     of the ``semantic.txt``.
   * Arrays: :meth:`LabelledMesh.from_arrays` takes per-face or per-vertex labels.

   Names for numeric labels come from a label file (:func:`read_label_table`):
   HM3D ``semantic.txt`` (``id,HEX,"name",region``), MP3D ``.house`` (``O``/``C``
   lines: mpcat40 name first, raw name second), JSON (``{"id": "name"}`` or
   ``{"objects": [{"id": .., "class_": ..}]}``), plain ``id,name`` lines, or a dict.
   With no ``labels`` argument, ``X.semantic.txt`` is looked up next to
   ``X.semantic.glb`` and ``X.house`` next to ``X_semantic.ply``.

2. **Map names to classes** (:func:`category_to_class`): normalised names
   (lower case, ``_`` for separators) are looked up in :data:`NAME_TO_CLASS`
   (synonyms: sofa -> couch, plant -> potted_plant, tv_monitor -> tv, ...), then by
   the singular, then by the head noun (last word: "office chair" -> chair).
   Names that do not resolve, and faces with no label, follow
   ``MeshImportConfig.unknown``: by default they stay in the scene as ``wall``
   (background structure, so they still block and occlude but never pose as a
   goal or distractor); ``None`` drops them; any class name relabels them. A
   ``name_map`` overrides the table (a ``None`` value drops that name). If no
   label resolves through the table, the import raises.

3. **Orient**: rotate ``up_axis`` to +z (``'auto'``: ``'y'`` for glTF/GLB, which
   HM3D and MP3D glb use, ``'z'`` otherwise); with ``align_walls``, turn about z so
   the dominant wall direction (modulo 90 degrees) lies along x; put the floor (the
   lowest upward-facing surface holding at least a quarter of the largest one's
   area, preferring faces labelled floor) at z = 0 and the xy minimum at the origin.

4. **Voxelise** each part at ``voxel_size`` (surface sampling finer than half a
   voxel), fill object interiors (closed cavities and, with ``solidify``, the gap
   between the lowest and highest voxel of every column), and merge voxels into
   axis-aligned boxes greedily (runs along x, grown along y, then z; the y-first
   cover is kept when it is smaller). Each box keeps the class and instance id.
   With ``object_shape='box'`` every object is instead one box yawed to the
   smallest rectangle around its footprint (one geom per object). Instances: every
   source object id (instance labels) or every 26-connected voxel component of a
   class (category labels); floor, wall and ceiling are structure (instance 0).
   The floor layer becomes one plane geom at z = 0; floor-labelled voxels above it
   (steps, stairs, upper storeys) stay boxes.

The result has one room covering the bounds, no doors, and one
:class:`ObjectInstance` per object (volume centroid; yaw 0 for voxel objects).
Geometry below the floor plane is dropped; ``max_height`` crops upper storeys;
``max_geoms`` guards against scenes too large to render.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import os
import re
from typing import Mapping

import numpy as np
from scipy import ndimage

from ecl_jax.scenes.classes import CLASS_NAMES, STRUCTURAL_CLASSES, class_id
from ecl_jax.scenes.config import ROOM_TYPES
from ecl_jax.scenes.furniture import instance_color
from ecl_jax.scenes.house import GeomBuilder, House, ObjectInstance, Room, yaw_quat

MESH_SUFFIXES: tuple[str, ...] = (".ply", ".glb", ".gltf", ".obj")
UP_AXES: tuple[str, ...] = ("auto", "x", "y", "z", "-x", "-y", "-z")
INSTANCE_FIELDS: tuple[str, ...] = ("object_id", "objectid", "instance_id", "instance")
CATEGORY_FIELDS: tuple[str, ...] = ("category_id", "category", "label", "class_id", "class")
UNLABELLED = -1
OBJECT_SHAPES: tuple[str, ...] = ("voxels", "box")

# Raw category names (normalised) -> our class names. Goal categories first.
NAME_TO_CLASS: dict[str, str] = {
    # Goal categories.
    **dict.fromkeys(("chair", "armchair", "office_chair", "dining_chair", "desk_chair", "swivel_chair",
                     "rocking_chair", "stool", "bar_stool", "highchair", "high_chair"), "chair"),
    **dict.fromkeys(("couch", "sofa", "sectional", "sectional_sofa", "loveseat", "love_seat", "settee",
                     "futon"), "couch"),
    **dict.fromkeys(("bed", "double_bed", "single_bed", "bunk_bed", "crib", "cot"), "bed"),
    **dict.fromkeys(("toilet", "toilet_bowl", "urinal"), "toilet"),
    **dict.fromkeys(("tv", "tv_monitor", "television", "tv_screen", "television_set", "tv_set", "monitor",
                     "flat_screen_tv", "flatscreen_tv"), "tv"),
    **dict.fromkeys(("potted_plant", "plant", "houseplant", "house_plant", "flower_pot", "flowerpot",
                     "plant_pot", "potted_flower", "flowers", "flower", "indoor_plant"), "potted_plant"),
    # Distractors.
    **dict.fromkeys(("table", "desk", "coffee_table", "dining_table", "side_table", "end_table",
                     "kitchen_table", "console_table", "computer_desk", "writing_desk"), "table"),
    **dict.fromkeys(("cabinet", "cupboard", "dresser", "wardrobe", "drawer", "drawers", "chest_of_drawers",
                     "nightstand", "night_stand", "bedside_table", "kitchen_cabinet", "counter",
                     "kitchen_counter", "countertop", "sideboard", "tv_stand", "closet", "kitchen_island",
                     "vanity", "filing_cabinet"), "cabinet"),
    **dict.fromkeys(("shelf", "shelves", "shelving", "bookshelf", "bookcase", "book_shelf", "rack",
                     "shelving_unit", "wall_shelf"), "shelf"),
    **dict.fromkeys(("sink", "washbasin", "wash_basin", "basin", "kitchen_sink", "bathroom_sink"), "sink"),
    **dict.fromkeys(("bathtub", "bath_tub", "bath", "tub"), "bathtub"),
    **dict.fromkeys(("refrigerator", "fridge", "freezer"), "refrigerator"),
    **dict.fromkeys(("lamp", "floor_lamp", "table_lamp", "desk_lamp", "lighting", "light", "ceiling_lamp",
                     "chandelier", "light_fixture", "pendant_lamp"), "lamp"),
    # Structure.
    **dict.fromkeys(("floor", "flooring", "ground", "rug", "carpet", "mat", "floor_mat", "doormat",
                     "stairs", "stair", "staircase", "step", "steps"), "floor"),
    **dict.fromkeys(("wall", "walls", "door", "door_frame", "doorframe", "window",
                     "window_frame", "column", "pillar", "beam", "railing", "banister", "curtain",
                     "curtains", "blinds", "board_panel", "partition", "fireplace", "wall_panel"), "wall"),
    **dict.fromkeys(("ceiling", "roof"), "ceiling"),
}


def normalize_name(name: str) -> str:
    """Lower case, separators (space, ``-``, ``/``, ``#``, ...) as single ``_``."""
    return re.sub(r"[^a-z0-9]+", "_", str(name).strip().lower()).strip("_")


def category_to_class(name: str, name_map: "Mapping[str, str | None] | None" = None) -> "str | None | bool":
    """Our class name for a raw category ``name``; ``None`` when ``name_map`` drops
    it; ``False`` when it does not resolve (then ``MeshImportConfig.unknown`` applies).

    Lookup order: ``name_map`` then :data:`NAME_TO_CLASS`, each for the normalised
    name, its singular (trailing ``s`` removed), and its head noun (last word).
    """
    overrides = {normalize_name(k): v for k, v in (name_map or {}).items()}
    key = normalize_name(name)
    if not key:
        return False
    words = key.split("_")
    candidates = [key, key[:-1] if key.endswith("s") else None, words[-1],
                  words[-1][:-1] if words[-1].endswith("s") else None]
    for cand in candidates:
        if cand is None:
            continue
        if cand in overrides:
            return overrides[cand]
        if cand in NAME_TO_CLASS:
            return NAME_TO_CLASS[cand]
    return False


@dataclasses.dataclass(frozen=True)
class MeshImportConfig:
    """How a labelled mesh becomes a scene. Lengths in metres.

    ``voxel_size``: edge of the voxels boxes are merged from. ``up_axis``: the
    mesh axis that points up (one of :data:`UP_AXES`). ``unknown``: class for
    unresolved names and unlabelled faces, ``None`` to drop them. ``name_map``:
    raw name -> class name (or ``None`` to drop), over :data:`NAME_TO_CLASS`.
    ``max_geoms``: raise if the scene needs more geoms. ``max_height``: drop
    geometry above this height over the floor (``None`` keeps all). ``solidify``:
    fill object columns between their lowest and highest voxel. ``object_shape``:
    ``'voxels'`` (merged voxel boxes) or ``'box'`` (one box per object, yawed to
    its smallest footprint rectangle: far fewer geoms, coarser shapes).
    ``align_walls``: turn the scene about z so its dominant wall direction lies
    along x (fewer boxes for scans taken at an angle). ``room_type``: of the
    single room. ``seed``: colours and ``House.seed``.
    """

    voxel_size: float = 0.1
    up_axis: str = "auto"
    unknown: "str | None" = "wall"
    name_map: Mapping = dataclasses.field(default_factory=dict)
    max_geoms: int = 4096
    max_height: "float | None" = None
    solidify: bool = True
    object_shape: str = "voxels"
    align_walls: bool = True
    room_type: str = "living_room"
    seed: int = 0

    def __post_init__(self) -> None:
        def fail(field: str, value, allowed: str) -> None:
            raise ValueError(f"MeshImportConfig.{field}={value!r}: {allowed}")

        if not 0.01 <= float(self.voxel_size) <= 1.0:
            fail("voxel_size", self.voxel_size, "must be in [0.01, 1.0] m")
        if self.up_axis not in UP_AXES:
            fail("up_axis", self.up_axis, f"must be one of {', '.join(UP_AXES)}")
        if self.unknown is not None and self.unknown not in CLASS_NAMES[1:]:
            fail("unknown", self.unknown, f"must be None (drop) or one of {', '.join(CLASS_NAMES[1:])}")
        bad = {k: v for k, v in dict(self.name_map).items() if v is not None and v not in CLASS_NAMES[1:]}
        if bad:
            fail("name_map", bad, f"values must be None (drop) or one of {', '.join(CLASS_NAMES[1:])}")
        if not isinstance(self.max_geoms, int) or self.max_geoms < 2:
            fail("max_geoms", self.max_geoms, "must be an integer >= 2")
        if self.max_height is not None and not float(self.max_height) > 0:
            fail("max_height", self.max_height, "must be None or > 0 m")
        if self.object_shape not in OBJECT_SHAPES:
            fail("object_shape", self.object_shape, f"must be one of {', '.join(OBJECT_SHAPES)}")
        if self.room_type not in ROOM_TYPES:
            fail("room_type", self.room_type, f"must be one of {', '.join(ROOM_TYPES)}")
        if not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            fail("seed", self.seed, "must be a non-negative integer")

    def replace(self, **changes) -> "MeshImportConfig":
        return dataclasses.replace(self, **changes)


@dataclasses.dataclass(frozen=True)
class LabelTable:
    """Names per numeric label (candidates, best first) and, for colour-coded
    meshes, the label of each 24-bit colour ``0xRRGGBB``."""

    names: dict
    colors: dict
    source: str


@dataclasses.dataclass
class LabelledMesh:
    """A triangle mesh with one integer label per face, in the file's own frame.

    ``vertices`` (V, 3) float64; ``faces`` (F, 3) int64; ``face_label`` (F,) int64
    (``UNLABELLED`` = -1 where a face has none; ``from_arrays`` maps every negative
    label to it); ``names`` maps a label to its
    candidate category names; ``kind`` is ``'instance'`` (a label is one object)
    or ``'category'`` (a label is a category; instances are found by
    connectivity); ``up_axis`` is the axis that points up in ``vertices``.
    """

    vertices: np.ndarray
    faces: np.ndarray
    face_label: np.ndarray
    names: dict
    kind: str = "instance"
    up_axis: str = "z"
    source: str = "<arrays>"

    @classmethod
    def from_arrays(cls, vertices, faces, names: Mapping, face_labels=None, vertex_labels=None,
                    kind: str = "instance", up_axis: str = "z", source: str = "<arrays>") -> "LabelledMesh":
        """Builds a labelled mesh from arrays; exactly one of ``face_labels`` (F,) or
        ``vertex_labels`` (V,) is given, ``names`` maps each label to a name (or a
        sequence of candidate names)."""
        vertices = np.asarray(vertices, np.float64)
        faces = np.asarray(faces, np.int64)
        if vertices.ndim != 2 or vertices.shape[1] != 3 or not len(vertices):
            raise ValueError(f"{source}: vertices must be a non-empty (V, 3) array, got shape {vertices.shape}")
        if faces.ndim != 2 or faces.shape[1] != 3 or not len(faces):
            raise ValueError(f"{source}: faces must be a non-empty (F, 3) array of triangles, got shape {faces.shape}")
        if faces.min() < 0 or faces.max() >= len(vertices):
            raise ValueError(f"{source}: face vertex indices must lie in 0..{len(vertices) - 1}")
        if (face_labels is None) == (vertex_labels is None):
            raise ValueError(f"{source}: give exactly one of face_labels (F,) or vertex_labels (V,)")
        if face_labels is not None:
            labels = np.asarray(face_labels).reshape(-1)
            if labels.shape[0] != len(faces):
                raise ValueError(f"{source}: face_labels has {labels.shape[0]} entries for {len(faces)} faces")
        else:
            vl = np.asarray(vertex_labels).reshape(-1)
            if vl.shape[0] != len(vertices):
                raise ValueError(f"{source}: vertex_labels has {vl.shape[0]} entries for {len(vertices)} vertices")
            labels = _majority(vl[faces])
        if kind not in ("instance", "category"):
            raise ValueError(f"{source}: kind={kind!r}; must be 'instance' or 'category'")
        if up_axis not in UP_AXES[1:]:
            raise ValueError(f"{source}: up_axis={up_axis!r}; must be one of {', '.join(UP_AXES[1:])}")
        names = {int(k): (v,) if isinstance(v, str) else tuple(v) for k, v in dict(names).items()}
        labels = labels.astype(np.int64)
        return cls(vertices, faces, np.where(labels < 0, UNLABELLED, labels), names, kind, up_axis, source)


# ----------------------------------------------------------------------------- label files


def read_label_table(labels, source: str = "labels") -> LabelTable:
    """Reads label names from a file path or a ``{label: name}`` dict (see module doc)."""
    if isinstance(labels, Mapping):
        names = {int(k): (v,) if isinstance(v, str) else tuple(v) for k, v in labels.items()}
        if not names:
            raise ValueError(f"{source}: the label dict is empty; expected {{label id: category name}}")
        return LabelTable(names, {}, source)
    path = os.fspath(labels)
    _check_file(path, "label file")
    with open(path, "r", encoding="utf-8", errors="replace") as f:
        text = f.read()
    if not text.strip():
        raise ValueError(f"label file {path!r} is empty; expected HM3D semantic.txt, MP3D .house, JSON or id,name lines")
    if path.lower().endswith(".house") or text.startswith("ASCII 1.1"):
        table = _read_house(text, path)
    elif path.lower().endswith((".json", ".scn")):
        table = _read_json(text, path)
    else:
        table = _read_txt(text, path)
    if not table.names:
        raise ValueError(f"label file {path!r} names no labels; expected HM3D semantic.txt (id,HEX,\"name\",region), "
                         f"MP3D .house (C and O lines), JSON ({{id: name}}) or id,name lines")
    return table


def _read_txt(text: str, path: str) -> LabelTable:
    names, colors = {}, {}
    rows = csv.reader(io.StringIO(text), skipinitialspace=True)
    for lineno, row in enumerate(rows, start=1):
        row = [c.strip() for c in row]
        if not row or not row[0] or row[0].startswith("#") or (lineno == 1 and "semantic" in row[0].lower()):
            continue
        try:
            label = int(row[0])
        except ValueError:
            raise ValueError(f"{path}:{lineno}: {','.join(row)!r} does not start with an integer label id; expected "
                             f"'id,HEX,\"name\",region' (HM3D) or 'id,name'") from None
        if len(row) >= 3 and re.fullmatch(r"[0-9a-fA-F]{6}", row[1]):
            names[label] = (row[2],)
            colors[int(row[1], 16)] = label
        elif len(row) >= 2:
            names[label] = (row[1],)
        else:
            raise ValueError(f"{path}:{lineno}: {row[0]!r} has no name; expected 'id,HEX,\"name\",region' or 'id,name'")
    return LabelTable(names, colors, path)


def _read_house(text: str, path: str) -> LabelTable:
    categories, names = {}, {}
    for lineno, line in enumerate(text.splitlines(), start=1):
        tok = line.split()
        if not tok:
            continue
        try:
            if tok[0] == "C":  # C index mapping_index raw_name mpcat40_index mpcat40_name ...
                categories[int(tok[1])] = (tok[5].replace("#", " "), tok[3].replace("#", " "))
            elif tok[0] == "O":  # O object_index region_index category_index ...
                names[int(tok[1])] = int(tok[3])
        except (IndexError, ValueError):
            raise ValueError(f"{path}:{lineno}: malformed {tok[0]} line in an MP3D .house file: {line[:80]!r}") from None
    return LabelTable({obj: categories[c] for obj, c in names.items() if c in categories}, {}, path)


def _read_json(text: str, path: str) -> LabelTable:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"label file {path!r} is not valid JSON: {e}") from None
    items = data.get("objects", data) if isinstance(data, dict) else data
    names = {}
    if isinstance(items, dict):
        for k, v in items.items():
            try:
                names[int(k)] = (v,) if isinstance(v, str) else tuple(v)
            except (TypeError, ValueError):
                raise ValueError(f"{path}: key {k!r} is not an integer label id; expected {{\"id\": \"name\"}}") from None
    elif isinstance(items, list):
        for obj in items:
            name = next((obj[k] for k in ("class_", "class_name", "category", "category_name", "name", "class")
                         if isinstance(obj, dict) and k in obj), None)
            if not isinstance(obj, dict) or "id" not in obj or name is None:
                raise ValueError(f"{path}: object entry {str(obj)[:80]!r} needs 'id' and one of class_, class_name, "
                                 f"category, name")
            names[int(obj["id"])] = (str(name),)
    return LabelTable(names, {}, path)


# ----------------------------------------------------------------------------- mesh loading


def _check_file(path: str, what: str) -> None:
    if not os.path.exists(path):
        raise ValueError(f"{what} {path!r} does not exist")
    if not os.path.isfile(path):
        raise ValueError(f"{what} {path!r} is not a file")
    if os.path.getsize(path) == 0:
        raise ValueError(f"{what} {path!r} is empty (0 bytes)")


def _default_label_file(path: str) -> "str | None":
    lower = path.lower()
    candidates = []
    if lower.endswith((".glb", ".gltf")):
        candidates.append(os.path.splitext(path)[0] + ".txt")  # X.semantic.glb -> X.semantic.txt
    if lower.endswith("_semantic.ply"):
        candidates.append(path[: -len("_semantic.ply")] + ".house")
    return next((c for c in candidates if os.path.isfile(c)), None)


def _majority(per_corner: np.ndarray) -> np.ndarray:
    """Per row of (F, 3) values: the value two or more corners share, else the first."""
    a, b, c = per_corner[:, 0], per_corner[:, 1], per_corner[:, 2]
    return np.where((b == c) & (a != b), b, a)


def _field_names(data) -> list[str]:
    if data is None:
        return []
    return list(data.keys()) if isinstance(data, dict) else list(data.dtype.names or ())


def _column(data, name: str):
    col = data[name]
    if isinstance(col, np.ndarray) and col.dtype.names:
        col = col["f1"]
    if isinstance(col, np.ndarray) and col.dtype != object and col.ndim == 2 and col.shape[1] == 1:
        col = col[:, 0]
    return col


def _fan_triangulate(polys, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Triangles (T, 3) and their labels from polygons: a (F, k) array or ragged rows."""
    if isinstance(polys, np.ndarray) and polys.dtype != object and polys.ndim == 2:
        groups = [(polys.astype(np.int64), labels)]
    else:
        rows = [np.asarray(p, np.int64).reshape(-1) for p in polys]
        lengths = np.array([len(r) for r in rows])
        groups = [(np.stack([rows[i] for i in np.nonzero(lengths == n)[0]]), labels[lengths == n])
                  for n in np.unique(lengths) if n >= 3]
    tris, labs = [], []
    for poly, lab in groups:
        for k in range(1, poly.shape[1] - 1):
            tris.append(poly[:, [0, k, k + 1]])
            labs.append(lab)
    if not tris:
        return np.zeros((0, 3), np.int64), np.zeros((0,), np.int64)
    return np.concatenate(tris), np.concatenate(labs)


def _ply_labels(mesh, path: str):
    """(vertices, faces, face_label, kind) from PLY label properties, or None."""
    raw = (mesh.metadata or {}).get("_ply_raw") or {}
    vdata = raw.get("vertex", {}).get("data")
    fdata = raw.get("face", {}).get("data")
    face_fields = {n.lower(): n for n in _field_names(fdata)}
    vertex_fields = {n.lower(): n for n in _field_names(vdata)}
    for fields, where in ((face_fields, "face"), (vertex_fields, "vertex")):
        for kind, options in (("instance", INSTANCE_FIELDS), ("category", CATEGORY_FIELDS)):
            hit = next((fields[o] for o in options if o in fields), None)
            if hit is None:
                continue
            vertices = np.column_stack([np.asarray(_column(vdata, a), np.float64) for a in "xyz"])
            index_name = next((face_fields[n] for n in ("vertex_indices", "vertex_index") if n in face_fields), None)
            if index_name is None:
                raise ValueError(f"mesh file {path!r}: PLY face element has no vertex_indices property")
            polys = _column(fdata, index_name)
            if where == "face":
                labels = np.asarray(_column(fdata, hit)).astype(np.int64).reshape(-1)
                faces, face_label = _fan_triangulate(polys, labels)
            else:
                faces, _ = _fan_triangulate(polys, np.zeros(len(polys), np.int64))
                vlab = np.asarray(_column(vdata, hit)).astype(np.int64).reshape(-1)
                face_label = _majority(vlab[faces])
            return vertices, faces, face_label, kind
    return None


def _rgb_codes(colors) -> np.ndarray:
    """0xRRGGBB codes (N,) of colours (N, 3 or 4): uint8, uint16 or floats in [0, 1]."""
    rgb = np.asarray(colors)[:, :3]
    if np.issubdtype(rgb.dtype, np.floating):
        rgb = np.round(np.clip(rgb, 0.0, 1.0) * 255) if rgb.size and rgb.max() <= 1.0 else np.round(rgb)
    elif rgb.dtype == np.uint16:
        rgb = np.round(rgb / 257.0)
    rgb = rgb.astype(np.int64)
    return (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]


def _color_codes(geom) -> "np.ndarray | None":
    """Per-face 0xRRGGBB codes from a trimesh geometry's visual, or None.

    Order: glTF ``COLOR_0`` kept beside a material (trimesh stores it as the vertex
    attribute ``color``), vertex colours, face colours, the base-colour texture at
    each face's centroid UV, the material's single colour.
    """
    visual = geom.visual
    faces = np.asarray(geom.faces)
    kind = getattr(visual, "kind", None)
    attributes = getattr(visual, "vertex_attributes", None) or {}
    if "color" in attributes and len(attributes["color"]) == len(geom.vertices):
        return _majority(_rgb_codes(attributes["color"])[faces])
    if kind == "vertex":
        return _majority(_rgb_codes(visual.vertex_colors)[faces])
    if kind == "face":
        return _rgb_codes(visual.face_colors)
    material = getattr(visual, "material", None)
    if material is None:
        return None
    image = getattr(material, "baseColorTexture", None)
    if image is None:
        image = getattr(material, "image", None)
    uv = getattr(visual, "uv", None)
    if image is not None and uv is not None and len(uv) == len(geom.vertices):
        pixels = np.asarray(image.convert("RGB"))
        h, w = pixels.shape[:2]
        centre = np.asarray(uv, np.float64)[faces].mean(axis=1) % 1.0
        col = np.clip(np.floor(centre[:, 0] * w), 0, w - 1).astype(int)
        row = np.clip(np.floor((1.0 - centre[:, 1]) * h), 0, h - 1).astype(int)
        return _rgb_codes(pixels[row, col])
    main = getattr(material, "main_color", None)
    if main is not None:
        return np.full(len(faces), _rgb_codes(np.asarray(main)[None])[0], np.int64)
    return None


def load_labelled_mesh(path, labels=None, up_axis: str = "auto") -> LabelledMesh:
    """Loads ``path`` (one of :data:`MESH_SUFFIXES`) with one label per face.

    ``labels`` is a label file or a ``{label: name}`` dict (default: the file next
    to the mesh, see module doc). ``up_axis`` ``'auto'`` means ``'y'`` for glTF/GLB
    and ``'z'`` otherwise. Raises ``ValueError`` for missing, empty or unreadable
    files and for meshes without labels.
    """
    import trimesh

    path = os.fspath(path)
    _check_file(path, "mesh file")
    suffix = os.path.splitext(path)[1].lower()
    if suffix not in MESH_SUFFIXES:
        raise ValueError(f"mesh file {path!r}: suffix {suffix!r} is not supported; allowed: {', '.join(MESH_SUFFIXES)}")
    if up_axis not in UP_AXES:
        raise ValueError(f"up_axis={up_axis!r}: must be one of {', '.join(UP_AXES)}")
    if up_axis == "auto":
        up_axis = "y" if suffix in (".glb", ".gltf") else "z"
    try:
        scene = trimesh.load(path, force="scene", process=False)
    except Exception as e:  # trimesh raises many types for corrupt files
        raise ValueError(f"mesh file {path!r} could not be read as {suffix[1:].upper()}: {type(e).__name__}: {e}") from None
    geoms = []
    for node in scene.graph.nodes_geometry:
        transform, geom_name = scene.graph[node]
        geom = scene.geometry[geom_name]
        if isinstance(geom, trimesh.Trimesh) and len(geom.faces):
            geoms.append((geom, np.asarray(transform, np.float64)))
    if not geoms:
        raise ValueError(f"mesh file {path!r} holds no triangles (trimesh read an empty or point-only geometry); "
                         f"expected a triangle mesh in one of {', '.join(MESH_SUFFIXES)}")
    label_path = labels if labels is not None else _default_label_file(path)
    table = read_label_table(label_path) if label_path is not None else None

    if suffix == ".ply" and len(geoms) == 1:
        found = _ply_labels(geoms[0][0], path)
        if found is not None:
            vertices, faces, face_label, kind = found
            if table is None:
                raise ValueError(
                    f"mesh file {path!r} has numeric PLY labels but no names for them: pass labels= an MP3D .house, "
                    f"HM3D semantic.txt, JSON {{id: name}} file, id,name lines, or a dict")
            vertices = trimesh.transformations.transform_points(vertices, geoms[0][1])
            return LabelledMesh.from_arrays(vertices, faces, table.names, face_labels=face_label, kind=kind,
                                            up_axis=up_axis, source=f"mesh file {path!r}")

    # Colour-coded labels, matched against the label table's hex colours.
    codes, verts, faces, offset = [], [], [], 0
    for geom, transform in geoms:
        c = _color_codes(geom)
        codes.append(np.full(len(geom.faces), -1, np.int64) if c is None else c)
        verts.append(trimesh.transformations.transform_points(np.asarray(geom.vertices, np.float64), transform))
        faces.append(np.asarray(geom.faces, np.int64) + offset)
        offset += len(geom.vertices)
    codes = np.concatenate(codes)
    if table is None or not table.colors or np.all(codes < 0):
        raise ValueError(
            f"mesh file {path!r} has no per-face labels: expected a PLY face or vertex property among "
            f"{', '.join(INSTANCE_FIELDS + CATEGORY_FIELDS)}, or vertex/face/texture colours matched by an HM3D "
            f"semantic.txt ('id,HEX,\"name\",region' lines) passed as labels= or found next to the mesh")
    lookup = np.vectorize(lambda c: table.colors.get(int(c), UNLABELLED), otypes=[np.int64])
    unique, inverse = np.unique(codes, return_inverse=True)
    face_label = lookup(unique)[inverse.reshape(-1)]
    if np.all(face_label == UNLABELLED):
        raise ValueError(f"mesh file {path!r}: no face colour matches a colour of {table.source!r} "
                         f"(saw {len(unique)} distinct colours, the file lists {len(table.colors)})")
    return LabelledMesh.from_arrays(np.concatenate(verts), np.concatenate(faces), table.names, face_labels=face_label,
                                    up_axis=up_axis, source=f"mesh file {path!r}")


# ----------------------------------------------------------------------------- conversion

_UP_ROTATIONS = {  # rotation taking the named axis to +z (right-handed)
    "z": np.eye(3),
    "-z": np.diag([1.0, -1.0, -1.0]),
    "y": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),
    "-y": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),
    "x": np.array([[0, 0, -1.0], [0, 1, 0], [1, 0, 0]]),
    "-x": np.array([[0, 0, 1.0], [0, 1, 0], [-1, 0, 0]]),
}
_FLOOR_BIN = 0.05  # metres, height histogram of upward surfaces
_FLOOR_SHARE = 0.25  # a floor candidate holds this share of the largest bin's area
_SNAP = 1e-6  # voxels: relative tolerance of the boundary test
_MERGED = -2  # part label of voxels merged over labels (named structure, category labels)
_PART_STRIDE = 1 << 40  # part code = class id * stride + (label - _MERGED)


def _floor_height(tri: np.ndarray, is_floor: np.ndarray) -> float:
    """Height of the lowest significant upward-facing surface of triangles (F, 3, 3)."""
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(normal, axis=1)
    nz = normal[:, 2] / np.maximum(2 * area, 1e-12)
    z = tri[:, :, 2].mean(axis=1)
    for candidates in (is_floor & (nz > 0.9), nz > 0.9, np.abs(nz) > 0.9):
        if area[candidates].sum() > 0:
            break
    else:
        return float(tri[:, :, 2].min())
    zc, ac = z[candidates], area[candidates]
    lo = zc.min()
    bins = np.floor((zc - lo) / _FLOOR_BIN).astype(np.int64)
    weight = np.bincount(bins, weights=ac)
    first = int(np.nonzero(weight >= _FLOOR_SHARE * weight.max())[0][0])
    near = np.abs(bins - first) <= 1
    order = np.argsort(zc[near])
    cum = np.cumsum(ac[near][order])
    return float(zc[near][order][np.searchsorted(cum, 0.5 * cum[-1])])


def _surface_voxels(tri: np.ndarray, face_part: np.ndarray, pitch: float, origin: np.ndarray,
                    z_cells: "tuple[int, int]", chunk: int = 1 << 21) -> tuple[np.ndarray, np.ndarray]:
    """Voxels touched by triangles (F, 3, 3), with the part of each triangle (F,).

    Triangles are sampled on a barycentric grid no coarser than half a voxel along
    every edge (plus the centroid). Voxel ``(i, j, k)`` spans ``origin + pitch *
    [i, i + 1)`` on each axis; only layers ``z_cells[0] <= k < z_cells[1]`` are
    kept. Returns the sorted unique (part (N,), cell (N, 3)) pairs.
    """
    edges = np.stack([tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 1], tri[:, 0] - tri[:, 2]], axis=1)
    n_div = np.maximum(1, np.ceil(np.linalg.norm(edges, axis=2).max(axis=1) / (0.5 * pitch))).astype(np.int64)
    lo = np.floor((tri.reshape(-1, 3).min(axis=0) - origin) / pitch).astype(np.int64) - 1
    dims = np.floor((tri.reshape(-1, 3).max(axis=0) - origin) / pitch).astype(np.int64) + 2 - lo
    num_cells = int(np.prod(dims))
    if (int(face_part.max()) + 1) * num_cells >= 2 ** 62:
        raise ValueError(f"scene too large for voxel_size={pitch} m: {dims.tolist()} voxels; use a larger voxel_size")
    keys = []
    for n in np.unique(n_div):
        (idx,) = np.nonzero(n_div == n)
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = i + j <= n
        bary = np.stack([i[keep], j[keep]], axis=1).astype(np.float64) / n  # weights of corners 1, 2
        bary = np.concatenate([bary, [[1 / 3, 1 / 3]]])  # plus the centroid
        step = max(1, chunk // len(bary))
        for s in range(0, len(idx), step):
            t = tri[idx[s: s + step]]
            p = (t[:, None, 0] + bary[None, :, :1] * (t[:, None, 1] - t[:, None, 0])
                 + bary[None, :, 1:] * (t[:, None, 2] - t[:, None, 0]))
            # A surface exactly on a voxel boundary goes to the upper voxel, whatever the rounding noise.
            cell = np.floor((p.reshape(-1, 3) - origin) / pitch + _SNAP).astype(np.int64)
            valid = (cell[:, 2] >= z_cells[0]) & (cell[:, 2] < z_cells[1])
            lin = np.ravel_multi_index(tuple((cell[valid] - lo).T), tuple(dims))
            part = np.repeat(face_part[idx[s: s + step]], len(bary))[valid]
            keys.append(np.unique(part * num_cells + lin))
    keys = np.unique(np.concatenate(keys)) if keys else np.zeros(0, np.int64)
    cells = np.stack(np.unravel_index(keys % num_cells, tuple(dims)), axis=1) + lo
    return keys // num_cells, cells


def voxel_boxes(occupied: np.ndarray) -> np.ndarray:
    """Greedy cover of a boolean voxel grid (X, Y, Z) by disjoint boxes.

    From each still-uncovered voxel (z slowest, x fastest) a run grows along x,
    then the run grows along y while whole rows are occupied, then the rectangle
    along z. Returns (N, 6) int64 ``[x0, x1, y0, y1, z0, z1]``, half-open.
    """
    occ = np.array(occupied, bool, copy=True)
    nx, ny, nz = occ.shape
    boxes = []
    for k, j, i in np.argwhere(occ.transpose(2, 1, 0)):
        if not occ[i, j, k]:
            continue
        i1 = i + 1
        while i1 < nx and occ[i1, j, k]:
            i1 += 1
        j1 = j + 1
        while j1 < ny and occ[i:i1, j1, k].all():
            j1 += 1
        k1 = k + 1
        while k1 < nz and occ[i:i1, j:j1, k1].all():
            k1 += 1
        occ[i:i1, j:j1, k:k1] = False
        boxes.append((i, i1, j, j1, k, k1))
    return np.asarray(boxes, np.int64).reshape(-1, 6)


def _dominant_yaw(tri: np.ndarray, is_wall: np.ndarray) -> float:
    """Yaw (radians, in [-pi/4, pi/4)) of the dominant direction of vertical faces,
    modulo 90 degrees; 0 when no direction dominates."""
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(normal, axis=1)
    vertical = np.abs(normal[:, 2]) < 0.3 * np.maximum(length, 1e-12)
    use = vertical & is_wall if np.any(vertical & is_wall) else vertical
    if not np.any(use):
        return 0.0
    phase = np.exp(4j * np.arctan2(normal[use, 1], normal[use, 0]))
    resultant = np.sum(length[use] * phase) / np.sum(length[use])
    return 0.25 * float(np.angle(resultant)) if abs(resultant) > 0.2 else 0.0


def _oriented_box(part_cells: np.ndarray, pitch: float, origin: np.ndarray, xy: "np.ndarray | None" = None):
    """(centre (3,), half extents (3,), yaw) of the yawed box around a part: its
    height from the voxel cells (N, 3), its footprint the smallest rectangle around
    ``xy`` (the part's source vertices) or, without them, the cell centres."""
    import trimesh

    if xy is None:
        xy = (np.unique(part_cells[:, :2], axis=0) + 0.5) * pitch + origin[:2]
    z0 = max(0.0, origin[2] + part_cells[:, 2].min() * pitch)
    z1 = origin[2] + (part_cells[:, 2].max() + 1) * pitch
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    if len(xy) < 3 or np.linalg.matrix_rank(xy - xy[0], tol=1e-6) < 2:
        half = np.maximum(0.5 * (hi - lo), 0.5 * pitch)
        return np.r_[0.5 * (lo + hi), 0.5 * (z0 + z1)], np.r_[half, 0.5 * (z1 - z0)], 0.0
    to_local, extents = trimesh.bounds.oriented_bounds_2D(xy)
    yaw = float(np.arctan2(to_local[0, 1], to_local[0, 0]))
    centre = -to_local[:2, :2].T @ to_local[:2, 2]
    half = np.maximum(0.5 * np.asarray(extents), 0.5 * pitch)
    return np.r_[centre, 0.5 * (z0 + z1)], np.r_[half, 0.5 * (z1 - z0)], yaw


def _box_geoms(boxes: np.ndarray, pitch: float, origin: np.ndarray) -> np.ndarray:
    """Voxel-index boxes (N, 6) as geoms (N, 7): centre, half extents, yaw 0; clipped to z >= 0."""
    lo = origin + boxes[:, [0, 2, 4]] * pitch
    hi = origin + boxes[:, [1, 3, 5]] * pitch
    lo[:, 2] = np.maximum(lo[:, 2], 0.0)
    return np.concatenate([0.5 * (lo + hi), 0.5 * (hi - lo), np.zeros((len(boxes), 1))], axis=1)


def _fewest_boxes(occ: np.ndarray) -> np.ndarray:
    """:func:`voxel_boxes` run along x first and along y first; the shorter cover."""
    along_x = voxel_boxes(occ)
    along_y = voxel_boxes(occ.transpose(1, 0, 2))[:, [2, 3, 0, 1, 4, 5]]
    return along_x if len(along_x) <= len(along_y) else along_y


def _solid(occ: np.ndarray, solidify: bool) -> np.ndarray:
    occ = ndimage.binary_fill_holes(occ)
    if solidify:
        idx = np.arange(occ.shape[2])
        lo = np.where(occ, idx, occ.shape[2]).min(axis=2)
        hi = np.where(occ, idx, -1).max(axis=2)
        occ = (idx >= lo[..., None]) & (idx <= hi[..., None])
    return occ


def mesh_to_house(mesh: LabelledMesh, config: "MeshImportConfig | None" = None) -> House:
    """Converts a :class:`LabelledMesh` into a :class:`House` (see module doc)."""
    cfg = config or MeshImportConfig()
    src = mesh.source
    up = mesh.up_axis if cfg.up_axis == "auto" else cfg.up_axis
    pitch = float(cfg.voxel_size)

    # Label -> class name, or None (drop).
    structural = {class_id(n) for n in STRUCTURAL_CLASSES}
    labels = np.unique(mesh.face_label)
    label_class, resolved, named_structure = {}, 0, set()
    for lab in labels.tolist():
        cls = False
        for name in mesh.names.get(lab, ()):
            cls = category_to_class(name, cfg.name_map)
            if cls is not False:
                break
        if cls is False:
            cls = cfg.unknown
        else:
            resolved += 1
            if cls in STRUCTURAL_CLASSES:
                named_structure.add(lab)  # voxelised together: one part per structural class
        label_class[lab] = None if cls is None else class_id(cls)
    if resolved == 0:
        seen = sorted({n for v in mesh.names.values() for n in v[:1]})[:12]
        raise ValueError(
            f"{src}: no label maps to a class of ours; names seen include {seen}. Known names are the keys of "
            f"mesh_import.NAME_TO_CLASS (classes: {', '.join(CLASS_NAMES[1:])}); add synonyms with "
            f"MeshImportConfig.name_map")
    face_class = np.array([-1 if label_class[l] is None else label_class[l] for l in labels.tolist()])[
        np.searchsorted(labels, mesh.face_label)]

    # Orientation and floor.
    verts = mesh.vertices @ _UP_ROTATIONS[up].T
    keep = face_class >= 0
    tri = verts[mesh.faces[keep]]
    fclass = face_class[keep]
    flabel = mesh.face_label[keep]
    if not len(tri):
        raise ValueError(f"{src}: every face was dropped by MeshImportConfig.unknown=None / name_map")
    if cfg.align_walls:
        yaw = _dominant_yaw(tri, fclass == class_id("wall"))
        c, s = np.cos(-yaw), np.sin(-yaw)
        tri = tri @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T
    floor_z = _floor_height(tri, fclass == class_id("floor"))
    tri = tri - np.array([0.0, 0.0, floor_z])
    zmin = tri[:, :, 2].min(axis=1)
    zmax = tri[:, :, 2].max(axis=1)
    keep = zmax >= -0.5 * pitch
    if cfg.max_height is not None:
        keep &= zmin <= cfg.max_height
    tri, fclass, flabel = tri[keep], fclass[keep], flabel[keep]
    if not len(tri):
        raise ValueError(f"{src}: no geometry between the floor and max_height={cfg.max_height}")
    tri[:, :, :2] -= tri[:, :, :2].reshape(-1, 2).min(axis=0)

    # Parts, voxelised one by one: a structural class (all labels named floor, wall or
    # ceiling merged), a class (category labels), or a single label (instance labels).
    if int(flabel.min()) < UNLABELLED or int(flabel.max()) >= _PART_STRIDE + _MERGED:
        raise ValueError(f"{src}: labels must lie in -1..{_PART_STRIDE + _MERGED - 1}, got {flabel.min()}..{flabel.max()}")
    merged = np.isin(flabel, sorted(named_structure)) | (mesh.kind == "category")
    part_codes, face_part = np.unique(fclass * _PART_STRIDE + (np.where(merged, _MERGED, flabel) - _MERGED),
                                      return_inverse=True)
    part_keys = np.stack([part_codes // _PART_STRIDE, part_codes % _PART_STRIDE + _MERGED], axis=1)
    origin = np.array([0.0, 0.0, -0.5 * pitch])
    top = np.inf if cfg.max_height is None else np.floor((cfg.max_height - origin[2]) / pitch) + 1
    face_part = face_part.reshape(-1)
    part_of, cells = _surface_voxels(tri, face_part, pitch, origin, (0, top))
    starts = np.searchsorted(part_of, np.arange(len(part_keys) + 1))
    face_order = np.argsort(face_part, kind="stable")
    face_starts = np.searchsorted(face_part[face_order], np.arange(len(part_keys) + 1))

    rng = np.random.default_rng([int(cfg.seed), 0x3E5])
    wall_rgba = instance_color(rng)
    wall_rgba[:3] = 0.55 + 0.45 * wall_rgba[:3]  # light walls, as the generator draws them
    structure_rgba = {class_id("floor"): instance_color(rng), class_id("wall"): wall_rgba,
                      class_id("ceiling"): np.array([0.92, 0.92, 0.9, 1.0], np.float32)}

    pieces = []  # (class id, geoms (N, 7): centre xyz, half extents xyz, yaw)
    for p, (cls, lab) in enumerate(part_keys.tolist()):
        if starts[p] == starts[p + 1]:
            continue
        part_cells = cells[starts[p]: starts[p + 1]]
        lo = part_cells.min(axis=0)
        grid = np.zeros(tuple(part_cells.max(axis=0) - lo + 1), bool)
        grid[tuple((part_cells - lo).T)] = True
        if cls == class_id("floor") and lo[2] == 0:
            grid[:, :, 0] = False  # the floor layer is the plane at z = 0
        if cls in structural and lab == _MERGED:
            pieces.append((cls, _box_geoms(_fewest_boxes(grid) + np.repeat(lo, 2), pitch, origin)))
            continue
        if lab != _MERGED:  # one source object (structure by the `unknown` rule included)
            grids = [grid]
            corners = tri[face_order[face_starts[p]: face_starts[p + 1]]].reshape(-1, 3)
            in_band = (corners[:, 2] >= origin[2]) & (corners[:, 2] <= top * pitch + origin[2])
            xy = corners[in_band, :2] if in_band.any() else None
        else:  # category labels: one instance per 26-connected component
            components, n = ndimage.label(grid, structure=np.ones((3, 3, 3), bool))
            grids, xy = [components == c for c in range(1, n + 1)], None
        for sub in grids:
            solid = _solid(sub, cfg.solidify)
            if not solid.any():
                continue
            if cfg.object_shape == "box":
                centre, half, yaw = _oriented_box(np.argwhere(solid) + lo, pitch, origin, xy)
                pieces.append((cls, np.r_[centre, half, yaw][None]))
            else:
                pieces.append((cls, _box_geoms(_fewest_boxes(solid) + np.repeat(lo, 2), pitch, origin)))

    num_geoms = 1 + sum(len(g) for _, g in pieces)
    if num_geoms > cfg.max_geoms:
        raise ValueError(
            f"{src}: the scene needs {num_geoms} geoms at voxel_size={pitch} m, more than MeshImportConfig.max_geoms="
            f"{cfg.max_geoms}; raise max_geoms, use a larger voxel_size, object_shape='box', crop with max_height, "
            f"or drop classes (e.g. name_map={{'ceiling': None}})")
    if num_geoms == 1:
        raise ValueError(f"{src}: nothing but the floor survived voxelisation; the scene would be empty")

    geoms = np.concatenate([g for _, g in pieces])
    c, s = np.abs(np.cos(geoms[:, 6])), np.abs(np.sin(geoms[:, 6]))
    reach = np.stack([c * geoms[:, 3] + s * geoms[:, 4], s * geoms[:, 3] + c * geoms[:, 4]], axis=1)
    xmin, ymin = np.minimum(0.0, (geoms[:, :2] - reach).min(axis=0))
    xmax, ymax = (geoms[:, :2] + reach).max(axis=0)
    bounds = (float(xmin), float(ymin), float(xmax), float(ymax))
    builder = GeomBuilder()
    margin = 0.5
    builder.add("plane", (0.5 * (xmax - xmin) + margin, 0.5 * (ymax - ymin) + margin, 0.5),
                (0.5 * (xmin + xmax), 0.5 * (ymin + ymax), 0.0), class_id("floor"), 0, structure_rgba[class_id("floor")])
    objects = []
    for cls, g in pieces:
        if cls in structural:
            inst, rgba = 0, structure_rgba[cls]
        else:
            inst, rgba = len(objects) + 1, instance_color(rng)
            volume = np.prod(g[:, 3:6], axis=1)
            centre = (g[:, :3] * volume[:, None]).sum(axis=0) / volume.sum()
            objects.append(ObjectInstance(inst, int(cls), 0, float(centre[0]), float(centre[1]), float(g[0, 6])))
        for row in g:
            builder.add("box", row[3:6], row[:3], cls, inst, rgba, yaw_quat(row[6]))
    arrays = builder.build()
    walls = np.isin(arrays["geom_class"], [class_id("wall"), class_id("ceiling")])
    tops = arrays["geom_pos"][:, 2] + arrays["geom_size"][:, 2]
    wall_height = float(tops[walls].max() if walls.any() else tops.max())
    return House(**arrays, rooms=[Room(*bounds, cfg.room_type)], doors=[], objects=objects,
                 bounds=bounds, wall_height=wall_height, seed=int(cfg.seed))


def import_mesh(path, labels=None, config: "MeshImportConfig | None" = None) -> House:
    """Loads a labelled mesh file and converts it to a :class:`House`.

    ``labels``: label file or ``{label: name}`` dict (see :func:`load_labelled_mesh`).
    """
    cfg = config or MeshImportConfig()
    return mesh_to_house(load_labelled_mesh(path, labels, cfg.up_axis), cfg)
