"""Procedural houses, scene pools, splits, navigation ground truth, save/load."""

from __future__ import annotations

import dataclasses
import itertools
import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
import skfmm
from scipy import ndimage

from ecl_jax.scenes import classes
from ecl_jax.scenes.classes import GOAL_CATEGORIES, class_id
from ecl_jax.scenes.config import HouseConfig
from ecl_jax.scenes.furniture import TEMPLATES
from ecl_jax.scenes.generator import generate_house, with_room_floors
from ecl_jax.mapping.config import MapConfig
from ecl_jax.scenes.house import GEOM_TYPES, is_opening, quat_to_mat
from ecl_jax.scenes.io import load_pool, load_scenes, save_scenes
from ecl_jax.scenes.mjcf import compile_house, house_to_mjcf, labels_from_model, layout_of
from ecl_jax.scenes.navigation import free_cells, local_half_extents, navigation_ground_truth, room_masks
from ecl_jax.scenes.pool import make_pool
from ecl_jax.scenes.splits import scene_seeds

CFG = HouseConfig()
SEEDS = list(range(12))


@pytest.fixture(scope="module")
def houses():
    return [generate_house(s, CFG) for s in SEEDS]


@pytest.fixture(scope="module")
def navs(houses):
    return [navigation_ground_truth(h, CFG) for h in houses[:4]]


def test_same_seed_same_house(houses):
    again = generate_house(SEEDS[3], CFG)
    assert again == houses[3]
    assert house_to_mjcf(again) == house_to_mjcf(houses[3])
    assert generate_house(SEEDS[4], CFG) != houses[3]


def test_floor_plan_follows_config(houses):
    for house in houses:
        assert CFG.min_rooms <= len(house.rooms) <= CFG.max_rooms
        assert CFG.wall_height[0] <= house.wall_height <= CFG.wall_height[1]
        for door in house.doors:
            assert door.width >= 0.9 - 1e-9
        walls = house.geom_class == class_id("wall")
        thickness = np.min(house.geom_size[walls, :2], axis=1) * 2
        assert np.allclose(thickness, CFG.wall_thickness)
        xmin, ymin, xmax, ymax = house.bounds
        assert xmax - xmin <= CFG.max_extent and ymax - ymin <= CFG.max_extent
    few = HouseConfig(min_rooms=2, max_rooms=2)
    assert all(len(generate_house(s, few).rooms) == 2 for s in range(4))
    many = HouseConfig(min_rooms=8, max_rooms=8)
    assert all(len(generate_house(s, many).rooms) == 8 for s in range(3))


def test_classes_and_distractors():
    assert len(classes.DISTRACTOR_CATEGORIES) >= 4
    assert set(GOAL_CATEGORIES) == {"chair", "couch", "bed", "toilet", "tv", "potted_plant"}
    assert classes.class_name(class_id("bed")) == "bed"
    for name in classes.OBJECT_CATEGORIES:
        assert name in TEMPLATES


def test_every_goal_category_is_placed(houses, navs):
    seen = {classes.CLASS_NAMES[o.class_id] for h in houses for o in h.objects}
    assert set(GOAL_CATEGORIES) <= seen
    present = np.any([n["goal_present"] for n in navs], axis=0)
    assert present.all(), dict(zip(GOAL_CATEGORIES, present))


def test_objects_are_several_labelled_primitives(houses):
    for house in houses:
        for obj in house.objects:
            mine = house.geom_instance == obj.instance_id
            assert np.all(house.geom_class[mine] == obj.class_id)
            if classes.CLASS_NAMES[obj.class_id] != "tv":
                assert mine.sum() >= 2
        structural = house.geom_instance == 0
        assert set(house.geom_class[structural]) <= {class_id(n) for n in classes.STRUCTURAL_CLASSES}


def test_colour_does_not_give_the_category_away():
    rgb, labels = [], []
    for seed in range(40):
        house = generate_house(1000 + seed, CFG)
        for obj in house.objects:
            mine = np.nonzero(house.geom_instance == obj.instance_id)[0]
            biggest = mine[np.argmax(np.prod(house.geom_size[mine] + 1e-3, axis=1))]
            rgb.append(house.geom_rgba[biggest, :3])
            labels.append(obj.class_id)
    rgb, labels = np.asarray(rgb), np.asarray(labels)
    cats = np.unique(labels)
    centroids = np.stack([rgb[labels == c].mean(0) for c in cats])
    predicted = cats[np.argmin(((rgb[:, None] - centroids[None]) ** 2).sum(-1), axis=1)]
    majority = np.max(np.bincount(labels)) / labels.size
    assert np.mean(predicted == labels) < majority + 0.1


def _obb(house, g):
    rot = quat_to_mat(house.geom_quat[g])
    return house.geom_pos[g], rot, local_half_extents(int(house.geom_type[g]), house.geom_size[g])


def _obb_overlap(a, b, tol=1e-4):
    """Separating-axis test of two oriented boxes (centre, rotation, half-extents)."""
    (ca, ra, ea), (cb, rb, eb) = a, b
    axes = [ra[:, i] for i in range(3)] + [rb[:, i] for i in range(3)]
    axes += [np.cross(ra[:, i], rb[:, j]) for i in range(3) for j in range(3)]
    d = cb - ca
    for axis in axes:
        n = np.linalg.norm(axis)
        if n < 1e-9:
            continue
        axis = axis / n
        reach = np.abs(ra.T @ axis) @ ea + np.abs(rb.T @ axis) @ eb
        if abs(d @ axis) > reach - tol:
            return False
    return True


def test_room_floors_give_each_room_its_own_floor(houses):
    """with_room_floors: one plane per room, in its own colour, tiling the house's single
    floor; nothing else changes, not even where the agent can stand."""
    house = houses[3]
    rooms = with_room_floors(house)
    is_floor = lambda h: (h.geom_type == GEOM_TYPES["plane"]) & (h.geom_class == class_id("floor"))
    planes = np.nonzero(is_floor(rooms))[0]
    assert planes.size == len(house.rooms) >= 2
    for name in ("geom_type", "geom_size", "geom_pos", "geom_quat", "geom_rgba", "geom_class", "geom_instance"):
        np.testing.assert_array_equal(getattr(rooms, name)[~is_floor(rooms)], getattr(house, name)[~is_floor(house)])
    colours = rooms.geom_rgba[planes]
    assert len({tuple(c) for c in colours}) == planes.size
    # Every point of the single floor (on a 2 cm grid) lies on exactly one room's plane, and each
    # room's centre on its own.
    (old,) = np.nonzero(is_floor(house))[0]
    lo, hi = house.geom_pos[old, :2] - house.geom_size[old, :2], house.geom_pos[old, :2] + house.geom_size[old, :2]
    x, y = np.meshgrid(np.arange(lo[0] + 0.013, hi[0], 0.02), np.arange(lo[1] + 0.013, hi[1], 0.02))
    inside = lambda g, px, py: ((np.abs(px - rooms.geom_pos[g, 0]) <= rooms.geom_size[g, 0])
                                & (np.abs(py - rooms.geom_pos[g, 1]) <= rooms.geom_size[g, 1]))
    np.testing.assert_array_equal(sum(inside(g, x, y).astype(int) for g in planes), 1)
    for room, g in zip(house.rooms, planes):
        assert inside(g, 0.5 * (room.xmin + room.xmax), 0.5 * (room.ymin + room.ymax))
    np.testing.assert_array_equal(free_cells(rooms, CFG), free_cells(house, CFG))
    assert with_room_floors(house) == rooms                          # a pure function of the house
    with pytest.raises(ValueError, match="0 rooms and 1 floor planes"):
        with_room_floors(dataclasses.replace(house, rooms=[]))
    with pytest.raises(ValueError, match=f"{len(house.rooms)} rooms and {planes.size} floor planes"):
        with_room_floors(rooms)                                       # not twice


def test_no_object_intersects_a_wall_or_another_object(houses):
    for house in houses[:6]:
        solid = [g for g in range(house.num_geoms)
                 if house.geom_type[g] != GEOM_TYPES["plane"] and house.geom_class[g] != class_id("ceiling")]
        boxes = {g: _obb(house, g) for g in solid}
        # Boxes whose bounding spheres are apart cannot overlap: only the others go to the
        # separating-axis test.
        centre = np.array([boxes[g][0] for g in solid])
        radius = np.array([np.linalg.norm(boxes[g][2]) for g in solid])
        near = np.linalg.norm(centre[:, None] - centre[None], axis=-1) <= radius[:, None] + radius[None]
        for (i, g), (j, h) in itertools.combinations(enumerate(solid), 2):
            ig, ih = house.geom_instance[g], house.geom_instance[h]
            if ig == ih or not near[i, j]:  # parts of one object (or two wall pieces) may touch
                continue
            assert not _obb_overlap(boxes[g], boxes[h]), (house.seed, g, h)


def test_every_room_reachable_from_every_other(houses, navs):
    for house, nav in zip(houses, navs):
        navigable = nav["navigable"]
        labels, n = ndimage.label(navigable)
        assert n == 1
        for mask in room_masks(house, CFG):
            assert np.any(navigable & mask)


def _check_fields_against_scikit_fmm(house, nav, cfg, categories: int = 3) -> int:
    """Asserts the goal distance fields of ``nav`` agree with scikit-fmm away from walls; returns
    how many fields were checked."""
    navigable = nav["navigable"]
    clearance = ndimage.distance_transform_edt(navigable) * cfg.cell_size
    checked = 0
    for k in np.nonzero(nav["goal_present"])[0][:categories]:
        ours = nav["goal_distance"][k]
        source = np.isfinite(ours) & (ours == 0)
        phi = np.where(source, -1.0, 1.0)
        ref = skfmm.distance(np.ma.MaskedArray(phi, ~navigable), dx=cfg.cell_size)
        ref = np.ma.filled(ref, np.inf) + cfg.cell_size / 2  # skfmm measures from the cell-boundary contour
        away = np.isfinite(ours) & np.isfinite(ref) & (clearance > 0.3) & (ref > 1.0)
        rel = np.abs(ours[away] - ref[away]) / ref[away]
        assert away.sum() > 500
        assert rel.max() < 0.05 and np.median(rel) < 0.01, (house.seed, k, rel.max())
        checked += 1
    return checked


def test_distance_fields_match_scikit_fmm(houses, navs):
    assert sum(_check_fields_against_scikit_fmm(h, n, CFG) for h, n in zip(houses[:2], navs[:2])) >= 3


def test_geodesic_is_never_shorter_than_euclidean(houses, navs):
    nav = navs[0]
    ours = nav["goal_distance"][np.argmax(nav["goal_present"])]
    source = np.argwhere(ours == 0)
    cells = np.argwhere(np.isfinite(ours))
    sample = cells[:: max(1, len(cells) // 200)]
    euclid = np.min(np.linalg.norm(sample[:, None] - source[None], axis=-1), axis=1) * CFG.cell_size
    assert np.all(ours[sample[:, 0], sample[:, 1]] >= euclid * 0.97 - CFG.cell_size)


def test_pool_under_jit_vmap_matches_mujoco(houses):
    chosen = houses[:3]
    pool = make_pool(chosen, CFG)
    assert pool.num_scenes == 3
    layout = layout_of(chosen)
    rng = np.random.default_rng(0)
    env_scene = jnp.array([2, 0, 1, 2])
    origins, dirs = [], []
    for s in np.asarray(env_scene):
        x0, y0, x1, y1 = chosen[s].bounds
        origins.append([rng.uniform(x0 + 0.5, x1 - 0.5), rng.uniform(y0 + 0.5, y1 - 0.5), 0.88])
        d = rng.normal(size=3)
        dirs.append(d / np.linalg.norm(d))
    origins, dirs = np.asarray(origins), np.asarray(dirs)

    from mujoco import mjx

    @jax.jit
    @jax.vmap
    def cast(scene, pnt, vec):
        model = pool.scene(scene).model
        data = mjx.kinematics(model, mjx.make_data(model))
        dist, geom = mjx.ray(model, data, pnt, vec)
        return dist, geom, pool.scene(scene).geometry.geom_class[geom]

    dist, geom, cls = cast(env_scene, jnp.asarray(origins, jnp.float32), jnp.asarray(dirs, jnp.float32))
    for e, s in enumerate(np.asarray(env_scene)):
        model = compile_house(chosen[s], layout)
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)
        geomid = np.zeros(1, np.int32)
        ref = mujoco.mj_ray(model, data, origins[e], dirs[e], None, 1, -1, geomid)
        if model.geom_type[geomid[0]] == GEOM_TYPES["cylinder"]:
            continue  # mjx.ray has no cylinders
        assert abs(float(dist[e]) - ref) < 1e-3
        assert int(geom[e]) == geomid[0]
        assert int(cls[e]) == labels_from_model(model)[0][geomid[0]]


def test_save_load_round_trip(tmp_path, houses, navs):
    directory = str(tmp_path / "val")
    save_scenes(directory, houses[:2], navs[:2], CFG, split="val", previews=True)
    loaded, nav_loaded, cfg, meta = load_scenes(directory)
    assert cfg == CFG and meta["split"] == "val"
    assert loaded == houses[:2]
    for a, b in zip(nav_loaded, navs[:2]):
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])
    model = mujoco.MjModel.from_xml_path(os.path.join(directory, "scene_0000.xml"))
    cls, inst = labels_from_model(model)
    np.testing.assert_array_equal(cls, houses[0].geom_class)
    np.testing.assert_array_equal(inst, houses[0].geom_instance)
    assert os.path.getsize(os.path.join(directory, "scene_0001.png")) > 10_000
    pool, _, _, _ = load_pool(directory)
    np.testing.assert_array_equal(np.asarray(pool.navigation.navigable[1]), navs[1]["navigable"])


def test_edited_truncated_or_swapped_scene_files_are_refused(tmp_path, houses, navs):
    """A scene directory whose files differ from what pool.json recorded does not load: each
    error names the file and says to make the directory again."""
    import json
    import shutil

    from ecl_jax.scenes.io import FORMAT_VERSION
    from ecl_jax.scenes.pool import pool_fingerprint

    good = tmp_path / "good"
    save_scenes(str(good), houses[:2], navs[:2], CFG, split="val", previews=False)
    _, nav_loaded, cfg, meta = load_scenes(str(good))
    layout = meta["layout"]
    assert pool_fingerprint(houses[:2], CFG, layout, nav_loaded) == pool_fingerprint(houses[:2], CFG, layout, navs[:2])

    def copy(name):
        shutil.copytree(good, tmp_path / name)
        return tmp_path / name

    def rewrite_npz(path, **changes):
        with np.load(path) as data:
            arrays = {k: data[k] for k in data.files}
        np.savez_compressed(path, **{**arrays, **changes})

    zeroed = copy("zeroed")                      # zeroed distance fields: a wrong DTS, silently
    rewrite_npz(zeroed / "scene_0001.npz", nav_goal_distance=np.zeros_like(navs[1]["goal_distance"]))
    with pytest.raises(ValueError, match=r"scene_0001\.npz: its contents differ.*make the directory again"):
        load_scenes(str(zeroed))
    swapped = copy("swapped")                    # one scene's file over another's: a house twice
    shutil.copy(swapped / "scene_0000.npz", swapped / "scene_0001.npz")
    with pytest.raises(ValueError, match=r"scene_0001\.npz: its contents differ"):
        load_scenes(str(swapped))
    coarse = copy("coarse")                      # pool.json's cell size edited: starts off the grid
    meta_coarse = json.loads((coarse / "pool.json").read_text())
    meta_coarse["house_config"]["cell_size"] = 0.1
    (coarse / "pool.json").write_text(json.dumps(meta_coarse))
    with pytest.raises(ValueError, match=r"house_config is not the one scene_0000\.npz was made with "
                                         r"\(cell_size: pool\.json 0\.1, file 0\.05\)"):
        load_scenes(str(coarse))
    with pytest.raises(ValueError, match=r"scene 0: the config's cell_size 0\.1 m.*give a 170x170 .*\(340, 340\)"):
        save_scenes(str(tmp_path / "unsaved"), houses[:1], navs[:1], CFG.replace(cell_size=0.1))
    truncated = copy("truncated")
    data = (truncated / "scene_0000.npz").read_bytes()
    (truncated / "scene_0000.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match=r"scene_0000\.npz: cannot be read, the file is truncated"):
        load_scenes(str(truncated))
    old = copy("old")                            # a directory of the format without digests
    meta_old = json.loads((old / "pool.json").read_text())
    meta_old["format_version"] = 1
    del meta_old["digests"]
    (old / "pool.json").write_text(json.dumps(meta_old))
    with pytest.raises(ValueError, match=f"format_version 1 .*reads {FORMAT_VERSION}; make the directory again"):
        load_scenes(str(old))
    with pytest.raises(ValueError, match=r"scene directory .*good: exists and is not empty.*--overwrite"):
        save_scenes(str(good), houses[2:3], navs[2:3], CFG, previews=False)
    save_scenes(str(good), houses[2:3], navs[2:3], CFG, previews=False, overwrite=True)
    assert sorted(os.listdir(good)) == ["pool.json", "scene_0000.npz", "scene_0000.xml"]   # no stale scene_0001
    # The fingerprint covers the contents: same seeds and geom counts, another grid.
    moved = dict(navs[1], navigable=np.roll(navs[1]["navigable"], 1, axis=0))
    assert pool_fingerprint(houses[:2], CFG, layout, [navs[0], moved]) != pool_fingerprint(houses[:2], CFG, layout, navs[:2])


def test_previews_draw_doorways_as_gaps_in_the_walls(houses, navs):
    """The preview of a house draws every door opening as a gap: the pixel at a door's centre
    shows the navigable cells, not the wall, while the same wall 0.1 m beyond the door's end
    (at least 0.25 m of wall lies there) is wall-coloured. The legend names the navigable
    cells and the classes drawn."""
    import matplotlib.pyplot as plt

    from ecl_jax.scenes.preview import NAVIGABLE_COLOR, plot_house

    wall = np.asarray(classes.color_table()[class_id("wall")], float)
    navigable = np.asarray(NAVIGABLE_COLOR[:3]) * 255
    checked = 0
    for house, nav in zip(houses[:2], navs[:2]):
        fig, ax = plt.subplots(figsize=(8, 7))
        plot_house(house, CFG, nav["navigable"], nav["grid_origin"], ax=ax)
        fig.canvas.draw()
        image = np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(float)

        def pixel(along, door):
            x, y = (along, door.line) if door.axis == 0 else (door.line, along)
            col, row = ax.transData.transform((x, y))
            return image[image.shape[0] - 1 - int(row), int(col)]

        for door in house.doors:
            np.testing.assert_allclose(pixel(0.5 * (door.lo + door.hi), door), navigable, atol=3)
            np.testing.assert_allclose(pixel(door.hi + 0.1, door), wall, atol=3)
            checked += 1
        labels = [t.get_text() for t in ax.get_legend().get_texts()]
        assert labels[0] == "navigable" and "wall" in labels and "ceiling" not in labels
        plt.close(fig)
    assert checked >= 4


def test_splits_never_overlap():
    train = scene_seeds("train", 1000)
    val = scene_seeds("val", 1000)
    test = scene_seeds("test", 1000)
    assert len(scene_seeds("train")) == 25 and len(scene_seeds("val")) == 5
    assert not set(train) & set(val) and not set(train) & set(test) and not set(val) & set(test)
    assert scene_seeds("val", 5, base_seed=1) != scene_seeds("val", 5, base_seed=0)


@pytest.mark.parametrize("field, value", [
    ("min_rooms", 0), ("max_rooms", 1), ("room_area", (-1.0, 5.0)), ("room_area", (20.0, 10.0)),
    ("wall_thickness", -0.1), ("door_width", (0.5, 0.8)), ("categories", ("chair", "unicorn")),
    ("categories", ()), ("cell_size", 0.0), ("agent_radius", -1.0), ("max_extent", 2.0),
    ("max_extent", float("inf")), ("max_extent", float("nan")),
])
def test_bad_config_raises(field, value):
    with pytest.raises(ValueError, match=field):
        HouseConfig(**{field: value})


HARD = HouseConfig.preset("hard")


@pytest.fixture(scope="module")
def hard_house():
    """One house of the hard preset (the first hard val scene) and its navigation ground truth."""
    house = generate_house(scene_seeds("val", 1)[0], HARD)
    # This file compiles with most XLA optimisations off (conftest); the Eikonal solver on the hard
    # grid runs about five times slower so, longer than the compile it saves.
    old = jax.config.values["jax_disable_most_optimizations"]
    jax.config.update("jax_disable_most_optimizations", False)
    try:
        return house, navigation_ground_truth(house, HARD)
    finally:
        jax.config.update("jax_disable_most_optimizations", old)


def test_hard_houses_have_a_hallway_l_shaped_rooms_narrow_doors_clutter_and_few_goals(hard_house):
    from ecl_jax.mapping.config import map_size_for
    from ecl_jax.mapping.map2d import required_size
    from ecl_jax.sim.episodes import start_reach

    house, nav = hard_house
    regions = house.room_regions()
    rooms = max(regions) + 1
    assert 8 <= rooms <= 16 and len(house.rooms) > rooms  # an L-shaped room is two rectangles
    xmin, ymin, xmax, ymax = house.bounds
    w, d = xmax - xmin, ymax - ymin
    assert 120 <= w * d <= 400 and max(w, d) > 12.8  # no 128-cell window of 10 cm holds the house
    # Episodes start with the headings from which the paper's 48 m map holds the house: from each
    # corner, its worst starts, some headings do.
    assert map_size_for(HARD) == 960 and np.hypot(w, d) <= np.sqrt(2) * HARD.map_reach
    yaws = np.linspace(-np.pi, np.pi, 721)
    for x, y in [(xmin, ymin), (xmax, ymin), (xmin, ymax), (xmax, ymax)]:
        starts = np.stack([np.full_like(yaws, x), np.full_like(yaws, y), yaws], -1)
        best = starts[np.argmin(start_reach(np.asarray(house.bounds), starts))]
        assert required_size(np.array([house.bounds]), best[None], np.zeros(1, int), MapConfig()) <= 960
    # A hallway that most rooms open onto (a door with the hallway on one side).
    hallway = {k for k, room in enumerate(house.rooms) if room.room_type == "corridor"}
    onto = {regions[door.room_a if door.room_b in hallway else door.room_b] for door in house.doors
            if (door.room_a in hallway) != (door.room_b in hallway)}
    assert hallway and len(onto) >= (rooms - 1) // 2
    # An L-shaped room: two rectangles joined over a whole wall whose union is no rectangle.
    l_shaped = 0
    for r in set(regions) - {regions[k] for k in hallway}:
        arms = [house.rooms[k] for k in range(len(regions)) if regions[k] == r]
        if len(arms) == 2:
            box = (max(a.xmax for a in arms) - min(a.xmin for a in arms)) * (max(a.ymax for a in arms) - min(a.ymin for a in arms))
            l_shaped += box > sum(a.area for a in arms) + 0.5
    assert l_shaped >= 1
    widths = [door.width for door, opening in ((dr, is_opening(dr, house.rooms[dr.room_a], house.rooms[dr.room_b]))
                                              for dr in house.doors) if not opening]
    assert min(widths) == pytest.approx(0.8) and max(widths) <= 1.1 + 1e-9
    # Clutter: unlabelled instances on the floor and on tops.
    clutter = [o for o in house.objects if o.class_id == class_id("clutter")]
    lowest = [house.geom_pos[house.geom_instance == o.instance_id, 2].min() for o in clutter]
    assert len(clutter) >= 5 and min(lowest) < 0.35 and max(lowest) > 0.4
    # One or two instances of each goal category present, and some categories absent.
    counts = np.array([sum(o.class_id == class_id(name) for o in house.objects) for name in GOAL_CATEGORIES])
    assert counts.max() <= 2 and (counts == 0).any() and np.array_equal(nav["goal_present"], counts > 0)


def test_hard_houses_are_one_component_with_every_room_reachable(hard_house):
    house, nav = hard_house
    labels, n = ndimage.label(nav["navigable"])
    assert n == 1
    for mask in room_masks(house, HARD):
        assert np.any(nav["navigable"] & mask)


def test_hard_distance_fields_match_scikit_fmm(hard_house):
    assert _check_fields_against_scikit_fmm(*hard_house, HARD, categories=2) == 2


def test_presets_and_impossible_houses_raise_naming_the_field():
    assert HouseConfig.preset("easy") == HouseConfig()
    assert HouseConfig.preset("hard", max_rooms=12).max_rooms == 12
    with pytest.raises(ValueError, match="presets are easy, hard"):
        HouseConfig.preset("medium")
    with pytest.raises(ValueError, match="floor_area"):  # 16 rooms in 100 m^2
        HouseConfig.preset("hard", min_rooms=16, floor_area=(80.0, 100.0))
    with pytest.raises(ValueError, match="min_rooms"):  # 16 rooms of 9 m^2 in a 10 m x 10 m house
        HouseConfig(min_rooms=16, max_rooms=16, max_extent=10.0, room_area=(9.0, 9.0), min_room_side=2.4)
    with pytest.raises(ValueError, match="max_rooms"):
        HouseConfig.preset("hard", max_rooms=17)
    with pytest.raises(ValueError, match="l_rooms"):
        HouseConfig(l_rooms=(1, 2))  # L-shaped rooms need the hallway layout
    with pytest.raises(ValueError, match="absent_goals"):
        HouseConfig.preset("hard", absent_goals=(0, 6))


def test_bad_inputs_raise(tmp_path, houses):
    with pytest.raises(ValueError, match="unicorn"):
        class_id("unicorn")
    with pytest.raises(ValueError, match="split"):
        scene_seeds("holdout")
    with pytest.raises(ValueError, match="seed"):
        generate_house(-1)
    with pytest.raises(ValueError, match="pool.json"):
        load_scenes(str(tmp_path / "missing"))
    with pytest.raises(ValueError, match="layout"):
        compile_house(houses[0], {"plane": 1, "box": 1})
    with pytest.raises(ValueError, match="at least one"):
        make_pool([], CFG)
    with pytest.raises(ValueError, match="no field"):
        HouseConfig.from_dict({"rooms": 3})
