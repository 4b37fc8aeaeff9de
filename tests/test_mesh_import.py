"""Mesh import: a small labelled room built here, written as PLY / GLB, imported."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest
import trimesh

from ecl_jax.scenes.classes import GOAL_CATEGORIES, class_id
from ecl_jax.scenes.config import HouseConfig
from ecl_jax.scenes.mesh_import import (
    LabelledMesh,
    MeshImportConfig,
    category_to_class,
    import_mesh,
    load_labelled_mesh,
    mesh_to_house,
    read_label_table,
    voxel_boxes,
)
from ecl_jax.scenes.mjcf import compile_house, labels_from_model
from ecl_jax.scenes.navigation import cell_centers, navigation_ground_truth

VOXEL = 0.1
OFFSET = np.array([3.0, -2.0, 1.2])  # the source frame is not ours: import must undo it
SHIFT = np.array([0.1, 0.1, 0.0])  # room coordinates -> imported coordinates (outer wall face at 0)
NAV_CFG = HouseConfig(max_rooms=2, max_extent=6.0, cell_size=0.1)

# label id -> (raw name, our class, centre, extents) in room coordinates (interior [0, 5] x [0, 4]).
PARTS = {
    1: ("floor", "floor", (2.5, 2.0, -0.025), (5.2, 4.2, 0.05)),
    2: ("wall", "wall", (2.5, -0.05, 1.25), (5.2, 0.1, 2.5)),
    3: ("wall", "wall", (2.5, 4.05, 1.25), (5.2, 0.1, 2.5)),
    4: ("wall", "wall", (-0.05, 2.0, 1.25), (0.1, 4.0, 2.5)),
    5: ("wall", "wall", (5.05, 2.0, 1.25), (0.1, 4.0, 2.5)),
    6: ("ceiling", "ceiling", (2.5, 2.0, 2.525), (5.2, 4.2, 0.05)),
    10: ("bed", "bed", (1.6, 2.85, 0.25), (2.0, 1.6, 0.5)),
    11: ("chair", "chair", (4.0, 1.0, 0.45), None),  # cylinder r 0.25, height 0.9
    12: ("sofa", "couch", (3.9, 3.55, 0.4), (1.8, 0.8, 0.8)),
    13: ("piano", None, (0.7, 0.7, 0.5), (0.8, 0.5, 1.0)),  # unknown name
}
NAMES = {k: v[0] for k, v in PARTS.items()}


def _room():
    """(vertices, faces, face_labels) of the room in room coordinates, z up."""
    meshes, labels = [], []
    for label, (_, _, centre, extents) in PARTS.items():
        if extents is None:
            m = trimesh.creation.cylinder(radius=0.25, height=0.9, sections=24)
        else:
            m = trimesh.creation.box(extents=extents)
        m.apply_translation(centre)
        meshes.append(m)
        labels.append(np.full(len(m.faces), label))
    mesh = trimesh.util.concatenate(meshes)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces), np.concatenate(labels)


def _part_bounds(label):
    _, _, centre, extents = PARTS[label]
    half = np.array([0.25, 0.25, 0.45]) if extents is None else 0.5 * np.asarray(extents)
    return np.asarray(centre) - half + SHIFT, np.asarray(centre) + half + SHIFT


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("meshes")
    verts, faces, labels = _room()
    src = verts + OFFSET
    # MP3D/Gibson-style PLY: a face property object_id; names in a JSON file.
    ply = trimesh.Trimesh(src, faces, process=False)
    ply.face_attributes["object_id"] = labels.astype(np.int32)
    (d / "room_semantic.ply").write_bytes(ply.export(file_type="ply", encoding="binary", include_attributes=True))
    (d / "names.json").write_text(json.dumps({str(k): v for k, v in NAMES.items()}))
    # The same PLY in ASCII with an MP3D .house next to it (mpcat40 name, then raw name).
    mp3d_dir = d / "mp3d"
    mp3d_dir.mkdir()
    (mp3d_dir / "room_semantic.ply").write_bytes(ply.export(file_type="ply", encoding="ascii", include_attributes=True))
    mpcat = {"floor": "floor", "wall": "wall", "ceiling": "ceiling", "bed": "bed", "chair": "chair",
             "sofa": "sofa", "piano": "objects"}
    cats = sorted(set(NAMES.values()))
    lines = ["ASCII 1.1", "H room a 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0"]
    lines += [f"C {i} {i} {c}#thing {i} {mpcat[c]} 0 0 0 0 0" if c == "piano" else f"C {i} {i} {c} {i} {mpcat[c]} 0 0 0 0 0"
              for i, c in enumerate(cats)]
    lines += [f"O {k} 0 {cats.index(n)} 0 0 0 1 0 0 0 1 0 1 1 1 0 0 0 0 0 0 0 0" for k, n in NAMES.items()]
    (mp3d_dir / "room.house").write_text("\n".join(lines) + "\n")
    # HM3D-style GLB: y up, one colour per object, semantic.txt next to it.
    to_y_up = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # z-up -> y-up
    hexes = {k: f"{(37 * k + 11) % 256:02X}{(91 * k + 7) % 256:02X}{(53 * k + 200) % 256:02X}" for k in NAMES}
    rgb = {k: [int(h[i: i + 2], 16) for i in (0, 2, 4)] + [255] for k, h in hexes.items()}
    vlabel = np.zeros(len(verts), np.int64)
    vlabel[faces.reshape(-1)] = np.repeat(labels, 3)
    colors = np.array([rgb[k] for k in vlabel], np.uint8)
    txt = ["HM3D Semantic Annotations"] + [f'{k},{hexes[k]},"{n}",0' for k, n in NAMES.items()]
    (d / "room.semantic.txt").write_text("\n".join(txt) + "\n")
    # COLOR_0 beside a material, as HM3D ships it (trimesh keeps it as a vertex attribute).
    visual = trimesh.visual.TextureVisuals(material=trimesh.visual.material.PBRMaterial(baseColorFactor=[200] * 4))
    visual.vertex_attributes["color"] = colors
    glb = trimesh.Trimesh(src @ to_y_up.T, faces, visual=visual, process=False)
    (d / "room.semantic.glb").write_bytes(glb.export(file_type="glb"))
    plain = trimesh.Trimesh(src @ to_y_up.T, faces, vertex_colors=colors, process=False)  # COLOR_0 alone
    (d / "plain.semantic.glb").write_bytes(plain.export(file_type="glb"))
    (d / "plain.semantic.txt").write_text("\n".join(txt) + "\n")
    # No labels at all.
    (d / "plain.ply").write_bytes(trimesh.Trimesh(src, faces, process=False).export(file_type="ply"))
    return d, labels


@pytest.fixture(scope="module")
def house(files):
    d, _ = files
    return import_mesh(d / "room_semantic.ply", labels=d / "names.json", config=MeshImportConfig(voxel_size=VOXEL))


def _object_boxes(house, cls_name):
    sel = house.geom_class == class_id(cls_name)
    lo = house.geom_pos[sel] - house.geom_size[sel]
    hi = house.geom_pos[sel] + house.geom_size[sel]
    return sel, lo, hi


def test_labels_survive_as_classes(house):
    present = {int(c) for c in np.unique(house.geom_class)}
    assert present == {class_id(n) for n in ("floor", "wall", "ceiling", "bed", "chair", "couch")}
    assert house.type_counts()["plane"] == 1 and house.geom_class[house.geom_type == 0].tolist() == [class_id("floor")]
    assert sorted(class_id(n) for n in ("bed", "chair", "couch")) == sorted(o.class_id for o in house.objects)
    for label in (10, 11, 12):  # every voxel of an object lies in its source bounds, give or take a voxel
        sel, lo, hi = _object_boxes(house, PARTS[label][1])
        assert len(set(house.geom_instance[sel])) == 1 and house.geom_instance[sel][0] > 0
        src_lo, src_hi = _part_bounds(label)
        assert np.all(lo >= src_lo - VOXEL - 1e-9) and np.all(hi <= src_hi + VOXEL + 1e-9)
        assert np.allclose(lo.min(axis=0), src_lo, atol=VOXEL) and np.allclose(hi.max(axis=0), src_hi, atol=VOXEL)
        obj = next(o for o in house.objects if o.class_id == class_id(PARTS[label][1]))
        assert np.allclose([obj.x, obj.y], 0.5 * (src_lo + src_hi)[:2], atol=VOXEL)
    structure = np.isin(house.geom_class, [class_id("floor"), class_id("wall"), class_id("ceiling")])
    assert np.all(house.geom_instance[structure] == 0)
    # Floor at z = 0, xy from 0; the closed bed is one solid box, not a shell.
    boxes = house.geom_type != 0
    assert np.all(house.geom_pos[boxes, 2] - house.geom_size[boxes, 2] >= -1e-9)
    assert np.allclose(house.bounds, (0.0, 0.0, 5.2, 4.2), atol=1.5 * VOXEL)
    assert np.sum(house.geom_class == class_id("bed")) <= 3
    assert house.num_geoms < 120
    assert house.wall_height == pytest.approx(2.55, abs=1.5 * VOXEL)


def test_unknown_names_follow_config(files):
    d, _ = files
    piano_lo, piano_hi = _part_bounds(13)

    def walls_at_piano(h):
        sel, lo, hi = _object_boxes(h, "wall")
        inside = np.all((lo >= piano_lo - VOXEL) & (hi <= piano_hi + VOXEL), axis=1)
        return int(inside.sum())

    default = import_mesh(d / "room_semantic.ply", labels=d / "names.json")
    dropped = import_mesh(d / "room_semantic.ply", labels=d / "names.json", config=MeshImportConfig(unknown=None))
    cabinet = import_mesh(d / "room_semantic.ply", labels=d / "names.json", config=MeshImportConfig(unknown="cabinet"))
    assert walls_at_piano(default) > 0 and walls_at_piano(dropped) == 0
    assert class_id("cabinet") not in default.geom_class and class_id("cabinet") in cabinet.geom_class
    remapped = import_mesh(d / "room_semantic.ply", labels=d / "names.json",
                           config=MeshImportConfig(name_map={"piano": "table", "ceiling": None}))
    assert class_id("table") in remapped.geom_class and class_id("ceiling") not in remapped.geom_class


def test_mjcf_and_navigation(house):
    model = compile_house(house)
    assert isinstance(model, mujoco.MjModel) and model.ngeom == house.num_geoms
    classes, instances = labels_from_model(model)
    assert np.array_equal(classes, house.geom_class) and np.array_equal(instances, house.geom_instance)
    nav = navigation_ground_truth(house, NAV_CFG)
    xs, ys = cell_centers(house, NAV_CFG)

    def cell(x, y):
        return int(np.argmin(np.abs(ys - y))), int(np.argmin(np.abs(xs - x)))

    assert nav["navigable"][cell(2.5, 1.2)], "open floor must be navigable"
    bed_centre = 0.5 * np.add(*_part_bounds(10))
    assert not nav["navigable"][cell(*bed_centre[:2])], "the bed must block"
    assert not nav["navigable"][cell(0.15, 2.0)], "walls must block"
    present = dict(zip(GOAL_CATEGORIES, nav["goal_present"]))
    assert present["bed"] and present["chair"] and present["couch"] and not present["toilet"]
    assert 0 < nav["goal_distance"][GOAL_CATEGORIES.index("bed")][cell(3.0, 0.6)] < 3.0


def test_glb_with_semantic_txt_matches_ply(files, house):
    d, labels = files
    mesh = load_labelled_mesh(d / "room.semantic.glb")  # semantic.txt found next to it; y up by default
    assert mesh.up_axis == "y" and np.array_equal(np.sort(mesh.face_label), np.sort(labels))
    plain = load_labelled_mesh(d / "plain.semantic.glb")
    assert np.array_equal(np.sort(plain.face_label), np.sort(labels))
    glb_house = mesh_to_house(mesh, MeshImportConfig(voxel_size=VOXEL))
    assert set(np.unique(glb_house.geom_class)) == set(np.unique(house.geom_class))
    assert np.allclose(glb_house.bounds, house.bounds, atol=1e-6)
    for a, b in zip(glb_house.objects, house.objects):
        assert a.class_id == b.class_id and np.allclose([a.x, a.y], [b.x, b.y], atol=VOXEL)


def test_textured_glb(tmp_path):
    """HM3D semantic meshes may carry their colours in a texture: one pixel per object here."""
    from PIL import Image

    verts, faces, labels = _room()
    ids = sorted(NAMES)
    img = np.zeros((4, 4, 3), np.uint8)
    for n, k in enumerate(ids):
        img[n // 4, n % 4] = (40 * k % 256, (70 * k + 5) % 256, (90 * k + 9) % 256)
    corners = verts[faces.reshape(-1)]  # unshared vertices: each face takes its object's pixel
    pixel = np.repeat([ids.index(k) for k in labels], 3)
    uv = np.stack([(pixel % 4 + 0.5) / 4, 1 - (pixel // 4 + 0.5) / 4], axis=1)
    material = trimesh.visual.material.PBRMaterial(baseColorTexture=Image.fromarray(img))
    mesh = trimesh.Trimesh(corners, np.arange(len(corners)).reshape(-1, 3), process=False,
                           visual=trimesh.visual.TextureVisuals(uv=uv, material=material))
    (tmp_path / "t.glb").write_bytes(mesh.export(file_type="glb"))
    hexes = {k: "%02X%02X%02X" % tuple(img[n // 4, n % 4]) for n, k in enumerate(ids)}
    (tmp_path / "t.txt").write_text("HM3D Semantic Annotations\n" + "".join(f'{k},{hexes[k]},"{NAMES[k]}",0\n' for k in ids))
    loaded = load_labelled_mesh(tmp_path / "t.glb", labels=tmp_path / "t.txt", up_axis="z")
    assert np.array_equal(loaded.face_label, labels)


def test_cli_writes_a_loadable_scene(files, tmp_path):
    import importlib.util
    import pathlib

    from ecl_jax.scenes.io import load_pool

    script = pathlib.Path(__file__).resolve().parents[1] / "experiments" / "import_mesh.py"
    spec = importlib.util.spec_from_file_location("import_mesh_cli", script)
    cli = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cli)
    d, _ = files
    out = tmp_path / "scene"
    assert cli.main([f"--mesh={d / 'room.semantic.glb'}", f"--out={out}", "--voxel=0.1", "--no-previews",
                     '--config={"max_rooms": 2, "max_extent": 6.0, "cell_size": 0.1}']) == 0
    pool, houses, cfg, meta = load_pool(str(out))  # on to the device, as a generated pool
    assert pool.num_scenes == 1 and meta["split"] == "imported" and cfg.cell_size == 0.1
    assert bool(pool.navigation.goal_present[0, GOAL_CATEGORIES.index("bed")])
    assert set(np.unique(pool.geometry.geom_class[0][pool.geometry.geom_enabled[0]])) == set(np.unique(houses[0].geom_class))


def test_ascii_ply_with_mp3d_house(files, house):
    d, _ = files
    mp3d = import_mesh(d / "mp3d" / "room_semantic.ply")  # room.house found next to it
    assert set(np.unique(mp3d.geom_class)) == set(np.unique(house.geom_class))
    assert [o.class_id for o in mp3d.objects] == [o.class_id for o in house.objects]


def _quad_ply(per_vertex: bool) -> str:
    """ASCII PLY of quads (Replica-style): a 4 x 4 m floor and a 1 m cube, labels 1 and 2."""
    floor = [(0, 0, 0), (4, 0, 0), (4, 4, 0), (0, 4, 0)]
    cube = [(x, y, z) for z in (0, 1) for y in (1, 2) for x in (1, 2)]
    quads = [(0, 1, 2, 3)] + [tuple(4 + i for i in q) for q in
                              ((0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5))]
    vlab = [1] * 4 + [2] * 8
    prop = "property int label\n"
    head = (f"ply\nformat ascii 1.0\nelement vertex 12\nproperty float x\nproperty float y\nproperty float z\n"
            f"{prop if per_vertex else ''}element face 7\nproperty list uchar int vertex_indices\n"
            f"{'' if per_vertex else 'property int object_id' + chr(10)}end_header\n")
    verts = "".join(" ".join(map(str, v)) + (f" {l}" if per_vertex else "") + "\n" for v, l in zip(floor + cube, vlab))
    faces = "".join(f"4 {' '.join(map(str, q))}" + ("" if per_vertex else f" {1 if k == 0 else 2}") + "\n"
                    for k, q in enumerate(quads))
    return head + verts + faces


@pytest.mark.parametrize("per_vertex", [False, True])
def test_ply_quads_and_vertex_properties(tmp_path, per_vertex):
    (tmp_path / "q.ply").write_text(_quad_ply(per_vertex))
    (tmp_path / "q.txt").write_text("1,floor\n2,double bed\n")
    mesh = load_labelled_mesh(tmp_path / "q.ply", labels=tmp_path / "q.txt")
    assert mesh.kind == ("category" if per_vertex else "instance") and len(mesh.faces) == 14
    assert np.array_equal(np.bincount(mesh.face_label), [0, 2, 12])
    h = mesh_to_house(mesh)
    (bed,) = np.nonzero(h.geom_class == class_id("bed"))
    assert len(bed) == 1 and np.allclose(h.geom_size[bed[0]], (0.5, 0.5, 0.5), atol=0.5 * VOXEL + 1e-6)


def test_vertex_labels_by_category(files):
    verts, faces, labels = _room()
    category = {"floor": 0, "wall": 1, "ceiling": 2, "bed": 3, "chair": 4, "sofa": 5, "piano": 6}
    vlabel = np.zeros(len(verts), np.int64)
    vlabel[faces.reshape(-1)] = np.repeat([category[NAMES[k]] for k in labels], 3)
    mesh = LabelledMesh.from_arrays(verts, faces, {v: k for k, v in category.items()}, vertex_labels=vlabel,
                                    kind="category")
    h = mesh_to_house(mesh, MeshImportConfig(voxel_size=0.2))
    assert sorted(o.class_id for o in h.objects) == sorted(class_id(n) for n in ("bed", "chair", "couch"))


def test_wall_alignment_and_box_objects():
    verts, faces, labels = _room()
    turn = trimesh.transformations.rotation_matrix(0.35, (0, 0, 1))[:3, :3]  # a scan taken at an angle
    turned = LabelledMesh.from_arrays(verts @ turn.T + OFFSET, faces, NAMES, face_labels=labels)
    aligned = mesh_to_house(turned)
    assert aligned.num_geoms < 20 and np.allclose(aligned.bounds, (0.0, 0.0, 5.2, 4.2), atol=1.5 * VOXEL)
    assert mesh_to_house(turned, MeshImportConfig(align_walls=False)).num_geoms > 5 * aligned.num_geoms
    boxes = mesh_to_house(turned, MeshImportConfig(object_shape="box", align_walls=False))
    for obj in boxes.objects:  # one yawed box per object, close to the source's size
        (g,) = np.nonzero(boxes.geom_instance == obj.instance_id)
        assert boxes.geom_class[g] == obj.class_id
    bed = np.nonzero(boxes.geom_class == class_id("bed"))[0]
    assert len(bed) == 1
    assert np.allclose(sorted(boxes.geom_size[bed[0], :2]), (0.8, 1.0), atol=VOXEL)
    assert boxes.geom_size[bed[0], 2] == pytest.approx(0.275, abs=VOXEL)
    assert abs(np.sin(2 * (2 * np.arctan2(boxes.geom_quat[bed[0], 3], boxes.geom_quat[bed[0], 0]) - 0.35))) < 0.1


def test_name_table():
    assert category_to_class("Sofa") == "couch"
    assert category_to_class("tv_monitor") == "tv" and category_to_class("Television") == "tv"
    assert category_to_class("plant") == "potted_plant" and category_to_class("Office Chair") == "chair"
    assert category_to_class("kitchen cabinets") == "cabinet" and category_to_class("rug") == "floor"
    assert category_to_class("piano") is False
    assert category_to_class("piano", {"piano": "table"}) == "table" and category_to_class("bed", {"bed": None}) is None


def test_voxel_boxes_cover_exactly():
    rng = np.random.default_rng(0)
    occ = rng.random((7, 6, 5)) < 0.5
    boxes = voxel_boxes(occ)
    count = np.zeros(occ.shape, int)
    for x0, x1, y0, y1, z0, z1 in boxes:
        count[x0:x1, y0:y1, z0:z1] += 1
    assert np.array_equal(count, occ.astype(int))
    assert len(voxel_boxes(np.ones((4, 3, 2), bool))) == 1


def test_label_files(tmp_path):
    txt = tmp_path / "a.semantic.txt"
    txt.write_text('HM3D Semantic Annotations\n3,FF0000,"potted plant",1\n4,00ff00,"chair",2\n')
    table = read_label_table(txt)
    assert table.names == {3: ("potted plant",), 4: ("chair",)} and table.colors == {0xFF0000: 3, 0x00FF00: 4}
    bad = tmp_path / "bad.txt"
    bad.write_text("chair,3\n")
    with pytest.raises(ValueError, match="integer label id"):
        read_label_table(bad)
    with pytest.raises(ValueError, match="label file .* does not exist"):
        read_label_table(tmp_path / "nope.txt")


def test_bad_inputs(files, tmp_path):
    d, _ = files
    with pytest.raises(ValueError, match="mesh file .*missing.ply.* does not exist"):
        import_mesh(tmp_path / "missing.ply")
    empty = tmp_path / "empty.ply"
    empty.write_bytes(b"")
    with pytest.raises(ValueError, match="empty"):
        import_mesh(empty)
    for suffix in (".ply", ".glb"):
        garbage = tmp_path / f"garbage{suffix}"
        garbage.write_bytes(np.random.default_rng(1).bytes(2048))
        with pytest.raises(ValueError, match="could not be read|no triangles"):
            import_mesh(garbage)
    hollow = tmp_path / "hollow.ply"  # a valid header with nothing in it: trimesh returns an empty scene
    hollow.write_text("ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
                      "property float z\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n")
    with pytest.raises(ValueError, match="no triangles"):
        import_mesh(hollow)
    with pytest.raises(ValueError, match="no per-face labels"):
        import_mesh(d / "plain.ply")
    with pytest.raises(ValueError, match="no names"):
        import_mesh(d / "room_semantic.ply")
    with pytest.raises(ValueError, match="no label maps to a class"):
        import_mesh(d / "room_semantic.ply", labels={k: "gizmo" for k in NAMES})
    stl = tmp_path / "room.stl"
    stl.write_bytes(b"solid x\nendsolid x\n")
    with pytest.raises(ValueError, match="suffix '.stl' is not supported; allowed: .ply"):
        import_mesh(stl)
    with pytest.raises(ValueError, match="max_geoms"):
        import_mesh(d / "room_semantic.ply", labels=d / "names.json", config=MeshImportConfig(max_geoms=10))
    with pytest.raises(ValueError, match="MeshImportConfig.voxel_size"):
        MeshImportConfig(voxel_size=0.0)
    with pytest.raises(ValueError, match="MeshImportConfig.unknown"):
        MeshImportConfig(unknown="piano")
