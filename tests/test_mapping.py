"""2-D map, 3-D point cloud, neighbour query: each against an independent numpy reference."""

from __future__ import annotations

import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ecl_jax.mapping import (
    EXPLORED,
    FIRST_CLASS,
    OBSTACLE,
    CloudConfig,
    FramePoints,
    MapConfig,
    egocentric_crop,
    frame_points,
    fuse,
    init_map2d,
    init_window,
    knn_brute,
    knn_grid,
    last_frames,
    map_points,
    push_frame,
    read_channels,
    reset_map2d,
    update_map2d,
    with_channels,
)
from ecl_jax.perception import BACKGROUND, NUM_LABELS, oracle
from ecl_jax.render.camera import Camera
from ecl_jax.scenes.classes import OBJECT_CATEGORIES, class_id

CAM = Camera(height=12, width=16)
MAP = MapConfig(size=272, cell_size=0.05, explored_range=3.0)
C = len(OBJECT_CATEGORIES)


def _np_points(depth: np.ndarray, pose, camera: Camera) -> np.ndarray:
    """Reference back-projection through the OpenCV intrinsics (not ``pixel_tangents``)."""
    k = camera.intrinsics()
    i, j = np.meshgrid(np.arange(camera.height), np.arange(camera.width), indexing="ij")
    x_cv = (j + 0.5 - k["cx"]) / k["fx"]  # right
    y_cv = (i + 0.5 - k["cy"]) / k["fy"]  # down
    fwd, left, up = depth, -x_cv * depth, -y_cv * depth
    c, s = np.cos(pose[2]), np.sin(pose[2])
    return np.stack([pose[0] + c * fwd - s * left, pose[1] + s * fwd + c * left, camera.mount_height + up], -1)


def _np_cells(xy: np.ndarray, cfg: MapConfig) -> np.ndarray:
    return np.stack([np.floor(xy[..., 1] / cfg.cell_size), np.floor(xy[..., 0] / cfg.cell_size)], -1).astype(int) + cfg.size // 2


def test_known_depth_image_projects_into_the_right_cells():
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.6, 2.5, CAM.shape).astype(np.float32)
    depth[0, :4] = CAM.max_depth  # no hit: neither obstacle nor class
    pose = np.array([0.3, -0.2, 0.7], np.float32)
    ref = _np_points(depth.astype(np.float64), pose.astype(np.float64), CAM)
    np.testing.assert_allclose(np.asarray(map_points(depth, pose, CAM)), ref, atol=1e-5)
    # Class: every hit pixel is a chair; obstacles are the hits within the height band.
    semantic = np.full(CAM.shape, class_id("chair"), np.int32)
    probs = oracle({"semantic": semantic, "depth": depth})
    m = jax.jit(lambda m, d, p, q: update_map2d(m, d, p, q, CAM, MAP))(init_map2d(MAP), depth, probs, pose)
    grid = np.asarray(m.grid)
    hit = depth < CAM.max_depth - 1e-4
    lo, hi = MAP.obstacle_heights
    want = {tuple(c) for c in _np_cells(ref, MAP)[hit & (ref[..., 2] >= lo) & (ref[..., 2] <= hi)]}
    got = {tuple(c) for c in np.argwhere(grid[..., OBSTACLE] == 255)}
    assert want == got and len(got) > 20
    chair = FIRST_CLASS + OBJECT_CATEGORIES.index("chair")
    want_cls = {tuple(c) for c in _np_cells(ref, MAP)[hit & (ref[..., 2] <= MAP.semantic_max_height)]}
    assert {tuple(c) for c in np.argwhere(grid[..., chair] == 255)} == want_cls
    assert set(np.unique(grid[..., FIRST_CLASS:])) <= {0, 255}
    # Points below the band (the floor) are never obstacles.
    floor = np.full(CAM.shape, CAM.max_depth, np.float32)
    floor[-3:] = (CAM.mount_height / ((np.arange(3)[::-1] + 0.5) * 2 / CAM.height * CAM.tan_half_vfov))[:, None]
    m2 = update_map2d(init_map2d(MAP), floor, oracle({"semantic": np.full(CAM.shape, class_id("floor")), "depth": floor}), pose, CAM, MAP)
    assert int(jnp.sum(m2.grid[..., OBSTACLE])) == 0 and int(jnp.sum(m2.grid[..., EXPLORED] > 0)) > 0


def _np_explored(depth: np.ndarray, pose, camera: Camera, cfg: MapConfig) -> np.ndarray:
    """(S, S) bool over the whole map: cell centres in the horizontal field of view whose
    z-depth is within their pixel column's deepest depth (capped at ``explored_range``)."""
    half = cfg.size // 2
    x = (np.arange(cfg.size) - half + 0.5) * cfg.cell_size
    dx, dy = x[None, :] - pose[0], x[:, None] - pose[1]
    fwd = np.cos(pose[2]) * dx + np.sin(pose[2]) * dy
    left = -np.sin(pose[2]) * dx + np.cos(pose[2]) * dy
    col = (1.0 - left / np.where(fwd > 0, fwd, 1.0) / camera.tan_half_hfov) * camera.width / 2
    reach = np.minimum(depth.max(axis=0), cfg.explored_range)
    inside = (fwd > 0) & (col >= 0) & (col < camera.width)
    return inside & (fwd <= reach[np.clip(np.floor(col).astype(int), 0, camera.width - 1)])


@pytest.mark.parametrize("heading", [0.0, 0.6, np.pi / 4, 2.2, -3 * np.pi / 4, np.pi])
def test_far_corners_of_the_view_stay_in_the_update_window(heading):
    """Hits at the corners of the field of view, explored cells out to the range and a step
    of ``max_step`` forward all land in the map, whichever way the agent faces (the window
    is placed ahead of the agent, not centred on it)."""
    cam = Camera(height=6, width=24)
    cfg = MapConfig(size=400, explored_range=5.0)
    rng = np.random.default_rng(2)
    depth = rng.uniform(4.0, cam.max_depth - 0.01, cam.shape).astype(np.float32)
    depth[:, ::5] = cam.max_depth  # no hit: explored out to the range
    probs = oracle({"semantic": np.full(cam.shape, class_id("chair"), np.int32), "depth": depth})
    prev = np.array([0.41, -0.33, heading], np.float32)
    pose = prev + np.array([cfg.max_step * np.cos(heading), cfg.max_step * np.sin(heading), 0.0], np.float32)
    update = jax.jit(lambda m, q: update_map2d(m, depth, probs, q, cam, cfg))
    m = update(update(init_map2d(cfg), prev), pose)
    grid = np.asarray(m.grid)
    ref = _np_points(depth.astype(np.float64), pose.astype(np.float64), cam)
    hit = depth < cam.max_depth - 1e-4
    chair = FIRST_CLASS + OBJECT_CATEGORIES.index("chair")
    new = {tuple(c) for c in _np_cells(ref, cfg)[hit & (ref[..., 2] <= cfg.semantic_max_height)]}
    assert len(new) > 30 and new <= {tuple(c) for c in np.argwhere(grid[..., chair] == 255)}
    explored = _np_explored(depth, pose.astype(np.float64), cam, cfg)
    got = grid[..., EXPLORED] > 0
    assert np.all(got[explored]) and explored.sum() > 5000
    path = prev[:2] + np.linspace(0.0, 1.0, cfg.trajectory_samples)[:, None] * (pose[:2] - prev[:2])
    assert np.all(np.asarray(m.visited)[tuple(_np_cells(path, cfg).T)] == 255)


@pytest.fixture(scope="module")
def room():
    """The hand-built room of test_env and an environment in it, with a start facing the pillar."""
    from test_env import CFG, tiny_room

    from ecl_jax.scenes.classes import goal_index
    from ecl_jax.scenes.pool import make_pool
    from ecl_jax.sim.env import EnvConfig, ObjectNavEnv
    from ecl_jax.sim.episodes import EpisodeSet

    pool = make_pool([tiny_room()], CFG)
    episodes = EpisodeSet(scene=jnp.zeros(2, jnp.int32),
                          start=jnp.asarray([[0.6, 1.5, 0.0], [3.0, 1.2, np.pi / 2]], jnp.float32),
                          goal=jnp.full(2, goal_index("bed"), jnp.int32),
                          optimal_length=jnp.asarray([2.0, 0.1], jnp.float32), pool_fingerprint=pool.fingerprint)
    return ObjectNavEnv(pool, episodes, EnvConfig(height=24, width=32, max_steps=6, min_visible_pixels=4))


def test_obstacle_and_explored_channels_on_a_hand_built_scene(room):
    state = jax.jit(room.reset_to)(0)  # at (0.6, 1.5) facing +x: the pillar at x 1.8-2.2, then the bed and wall
    obs = state.obs
    cam = room.camera
    probs = oracle({"semantic": obs["semantic"], "depth": obs["depth"]})
    m = update_map2d(init_map2d(MAP), obs["depth"], probs, obs["pose"], cam, MAP)
    grid = np.asarray(m.grid)
    start = np.array([0.6, 1.5])
    # Obstacles: every obstacle cell's centre lies on a tall-enough geom (pillar, bed headboard, walls) in world x, y.
    cells = np.argwhere(grid[..., OBSTACLE] > 0)
    xy = (cells[:, ::-1] - MAP.size // 2 + 0.5) * MAP.cell_size + start
    pillar = (np.abs(xy[:, 0] - 2.0) <= 0.2 + 0.05) & (np.abs(xy[:, 1] - 1.5) <= 0.2 + 0.05)
    bed = (xy[:, 0] >= 2.0 - 0.05) & (np.abs(xy[:, 1] - 2.4) <= 0.5 + 0.05)
    walls = (xy[:, 0] >= 3.9 - 0.05) | (xy[:, 1] <= 0.05 + 0.05) | (xy[:, 1] >= 2.95 - 0.05)
    assert len(cells) > 10 and np.all(pillar | bed | walls)
    assert np.sum(pillar & (xy[:, 0] < 1.85)) >= 3  # the pillar's front face is seen
    # Explored: reference by marching each pixel column's top-down ray to its deepest z-depth.
    depth = np.asarray(obs["depth"])[..., 0]
    # Each column covers the directions between its pixel edges; march 8 sub-rays per column.
    tan = cam.tan_half_hfov
    ref = np.zeros((MAP.size, MAP.size), bool)
    for j in range(cam.width):
        reach = min(depth[:, j].max(), MAP.explored_range)
        f = np.arange(0.005, reach, 0.01)
        for u in (1.0 - 2.0 * (j + (np.arange(8) + 0.5) / 8) / cam.width) * tan:
            ii, jj = _np_cells(np.stack([f, f * u], -1), MAP).T
            ref[ii, jj] = True
    got = grid[..., EXPLORED] > 0
    inter, union = np.sum(got & ref), np.sum(got | ref)
    assert inter / union > 0.9, inter / union
    behind = _np_cells(np.array([-0.5, 0.0]), MAP)
    assert not got[tuple(behind)]
    assert not got[tuple(_np_cells(np.array([4.5 - 0.6, 0.0]), MAP))]  # beyond the east wall


def test_trajectory_and_egocentric_crop():
    m = init_map2d(MAP)
    depth = np.full(CAM.shape, CAM.max_depth, np.float32)
    probs = oracle({"semantic": np.zeros(CAM.shape, np.int32), "depth": depth})
    for x in (0.0, 0.25, 0.5):
        m = update_map2d(m, depth, probs, jnp.asarray([x, 0.0, np.pi / 2]), CAM, MAP)
    visited = np.argwhere(np.asarray(m.visited) > 0)
    np.testing.assert_array_equal(np.unique(visited[:, 0]), [MAP.size // 2])
    assert visited[:, 1].min() == MAP.size // 2 and visited[:, 1].max() == MAP.size // 2 + 10
    # Mark one obstacle cell 1 m ahead of the agent (facing +y): it shows above the centre of a rotated crop.
    cell = _np_cells(np.array([0.5, 1.0]), MAP)
    m = with_channels(m, m.channels.at[cell[0], cell[1], OBSTACLE].set(255))
    crop = np.asarray(egocentric_crop(m, MAP, size=64, scale=1, rotate=True))
    assert crop.shape == (64, 64, MAP.num_channels + 1)
    r, c = np.argwhere(crop[..., OBSTACLE] > 0)[0]
    assert (r, c) in {(11, 31), (11, 32), (12, 31), (12, 32)}  # 20 cells above the centre (32, 32)
    coarse = np.asarray(egocentric_crop(m, MAP, size=16, scale=4, rotate=False))
    assert coarse.shape == (16, 16, MAP.num_channels + 1) and coarse[..., OBSTACLE].sum() == 1.0
    assert coarse[..., -1].max() == 1.0  # trajectory channel


def test_max_fusion_on_constructed_collisions():
    v = 0.05
    rng = np.random.default_rng(1)
    centres = np.array([[0.125, 0.125, 0.525], [1.025, -0.475, 0.275], [2.075, 0.025, 1.025]])
    xyz, probs, valid = [], [], []
    for k, c in enumerate(centres):  # 3 voxels with 1, 3 and 5 points
        for _ in range(2 * k + 1):
            xyz.append(c + rng.uniform(-0.02, 0.02, 3))
            probs.append(rng.dirichlet(np.ones(C)))
            valid.append(True)
    xyz.append([0.13, 0.12, 0.52])  # an invalid point in voxel 0: ignored
    probs.append(np.full(C, 1.0))
    valid.append(False)
    perm = rng.permutation(len(xyz))
    pts = FramePoints(xyz=jnp.asarray(np.array(xyz)[perm], jnp.float32), probs=jnp.asarray(np.array(probs)[perm], jnp.float32),
                      valid=jnp.asarray(np.array(valid)[perm]))
    out = jax.jit(fuse, static_argnums=1)(pts, v)
    n = int(out.num_valid)
    assert n == 3 and out.xyz.shape == (len(xyz), 3) and not bool(out.valid[3:].any())
    # Reference: group by voxel with a dict.
    groups: dict = {}
    for x, p, ok in zip(np.array(xyz), np.array(probs), valid):
        if ok:
            groups.setdefault(tuple(np.floor(x / v).astype(int)), []).append((x, p))
    ref = {key: (np.mean([x for x, _ in g], 0), np.max([p for _, p in g], 0), len(g)) for key, g in groups.items()}
    for i in range(n):
        key = tuple(np.floor(np.asarray(out.xyz[i]) / v).astype(int))
        mean, pmax, count = ref[key]
        np.testing.assert_allclose(np.asarray(out.xyz[i]), mean, atol=1e-6)
        np.testing.assert_allclose(np.asarray(out.probs[i]), pmax, atol=1e-6)   # per-class maxima
        assert int(out.count[i]) == count
    # Two frames of one voxel, one voting chair 0.9 and one couch 0.9: both keep 0.9 (a
    # renormalised 0.45 would fail every eta >= 0.5 of the discriminator).
    chair, couch = OBJECT_CATEGORIES.index("chair"), OBJECT_CATEGORIES.index("couch")
    votes = np.zeros((2, C), np.float32)
    votes[0, chair], votes[0, couch], votes[1, couch], votes[1, chair] = 0.9, 0.05, 0.9, 0.05
    two = fuse(FramePoints(xyz=jnp.full((2, 3), 0.51), probs=jnp.asarray(votes), valid=jnp.ones(2, bool)), v)
    assert int(two.num_valid) == 1
    np.testing.assert_allclose(np.asarray(two.probs[0]), votes.max(0), atol=1e-6)


def _match(points: np.ndarray, reference: np.ndarray) -> list[int]:
    """Index of the reference point each point coincides with (to 1e-4 m)."""
    d = np.linalg.norm(points[:, None] - reference[None], axis=-1)
    assert np.all(d.min(1) < 1e-4)
    return d.argmin(1).tolist()


def test_frame_sampling_uses_the_segmenter_output():
    cfg = CloudConfig(points_per_frame=20, window=3)
    depth = np.full(CAM.shape, 2.0, np.float32)
    depth[:, :2] = CAM.max_depth  # no hit
    probs = np.zeros(CAM.shape + (NUM_LABELS,), np.float32)
    probs[..., BACKGROUND] = 1.0
    chosen = np.zeros(CAM.shape, bool)
    chosen[3:5, 1:9] = True  # 16 object pixels, two of them without a hit
    probs[chosen] = np.eye(NUM_LABELS)[OBJECT_CATEGORIES.index("tv")] * 0.7 + np.eye(NUM_LABELS)[BACKGROUND] * 0.3
    f = frame_points(depth, probs, jnp.zeros(3), jax.random.PRNGKey(0), CAM, cfg)
    assert int(f.valid.sum()) == 14  # every eligible pixel once (fewer than 20)
    ref = _np_points(depth.astype(np.float64), np.zeros(3), CAM)[chosen & (depth < CAM.max_depth)]
    got = np.asarray(f.xyz)[np.asarray(f.valid)]
    assert sorted(_match(got, ref)) == list(range(len(ref)))
    np.testing.assert_allclose(np.asarray(f.probs)[np.asarray(f.valid)].sum(-1), 0.7, atol=1e-6)
    # Uniform without replacement when there are more eligible pixels than points.
    probs[..., :] = np.eye(NUM_LABELS)[0]
    pixels = _np_points(depth.astype(np.float64), np.zeros(3), CAM).reshape(-1, 3)
    counts = np.zeros(CAM.height * CAM.width)
    sample = jax.jit(lambda key: frame_points(depth, probs, jnp.zeros(3), key, CAM, cfg))
    for seed in range(60):
        f = sample(jax.random.PRNGKey(seed))
        assert bool(f.valid.all())
        drawn = _match(np.asarray(f.xyz), pixels)
        assert len(set(drawn)) == 20
        counts[drawn] += 1
    eligible = (depth < CAM.max_depth).reshape(-1)
    assert counts[~eligible].sum() == 0 and counts[eligible].min() > 0
    expected = 60 * 20 / eligible.sum()
    chi2 = np.sum((counts[eligible] - expected) ** 2 / expected)
    assert chi2 < 2 * eligible.sum()  # dof = eligible - 1; a biased sampler lands far above


def test_window_drops_the_oldest_frame():
    cfg = CloudConfig(points_per_frame=4, window=3)
    w = init_window(cfg)
    push = jax.jit(chex.assert_max_traces(push_frame, n=1))
    for t in range(4):
        frame = FramePoints(xyz=jnp.full((4, 3), float(t)), probs=jnp.full((4, C), 1.0 / C), valid=jnp.ones(4, bool))
        w = push(w, frame)
        chex.assert_shape(w.xyz, (3, 4, 3))
    chex.clear_trace_counter()
    kept = set(np.asarray(w.xyz)[..., 0].ravel().tolist())
    assert kept == {1.0, 2.0, 3.0}  # frame 0 is gone
    newest = last_frames(w, 2)
    np.testing.assert_array_equal(np.asarray(newest.xyz)[:, 0], [3.0] * 4 + [2.0] * 4)
    assert bool(newest.valid.all())
    fresh = init_window(cfg)
    assert not bool(last_frames(push_frame(fresh, frame), 3).valid[4:].any())  # empty slots are invalid


def _np_knn(xyz, valid, k, rows=None):
    q = len(xyz)
    rows = np.arange(q) if rows is None else rows
    d = np.linalg.norm(xyz[rows][:, None] - xyz[None], axis=-1)
    d[:, ~valid] = np.inf
    d[np.arange(len(rows)), rows] = np.inf
    order = np.argsort(d, axis=1, kind="stable")[:, :k]
    dist = np.take_along_axis(d, order, 1)
    ok = np.isfinite(dist) & valid[rows][:, None]
    return order, dist, ok


@pytest.mark.parametrize("method", ["grid", "brute"])
def test_neighbour_query_equals_brute_force_knn(method):
    rng = np.random.default_rng(2)
    # Dense clusters (grid-certified), isolated points (fallback), a packed cell (overflow), invalid slots.
    parts = [rng.normal([0.0, 0.0, 0.5], 0.08, (150, 3)), rng.uniform(-3, 3, (40, 3)),
             rng.normal([1.0, 1.0, 1.0], 0.01, (40, 3)), rng.uniform(-0.1, 0.1, (26, 3))]
    xyz = np.concatenate(parts).astype(np.float32)
    valid = rng.uniform(size=len(xyz)) > 0.1
    k = 8
    if method == "grid":
        fn = jax.jit(lambda x, v: knn_grid(x, v, k, cell=0.15, capacity=16, block=64, fallback_block=32))
    else:
        fn = jax.jit(lambda x, v: knn_brute(x, v, k, block=100))
    nb = fn(xyz, valid)
    order, dist, ok = _np_knn(xyz.astype(np.float64), valid, k)
    np.testing.assert_array_equal(np.asarray(nb.valid), ok)
    np.testing.assert_array_equal(np.where(ok, np.asarray(nb.index), -1), np.where(ok, order, -1))
    np.testing.assert_allclose(np.where(ok, np.asarray(nb.distance), 0), np.where(ok, dist, 0), atol=1e-5)
    # Fewer than k other valid points: the rest is masked.
    few = np.zeros(len(xyz), bool)
    few[:5] = True
    nb = fn(xyz, few)
    assert np.asarray(nb.valid)[:5].sum(1).tolist() == [4] * 5 and not np.asarray(nb.valid)[5:].any()
    if method == "brute":  # a subset of query rows
        rows = np.array([3, 10, 200], np.int32)
        sub = knn_brute(xyz, valid, k, query=rows)
        order, _, ok = _np_knn(xyz.astype(np.float64), valid, k, rows)
        np.testing.assert_array_equal(np.where(ok, np.asarray(sub.index), -1), np.where(ok, order, -1))


def test_bad_inputs_raise_naming_the_field():
    m = init_map2d(MAP)
    depth = np.full(CAM.shape, 2.0, np.float32)
    with pytest.raises(ValueError, match=r"probs.shape\[-1\]=13.*must be C \+ 1 = 14"):
        update_map2d(m, depth, np.zeros(CAM.shape + (13,), np.float32), jnp.zeros(3), CAM, MAP)
    with pytest.raises(ValueError, match=r"probs.shape\[-1\]=15"):
        frame_points(depth, np.zeros(CAM.shape + (15,), np.float32), jnp.zeros(3), jax.random.PRNGKey(0), CAM, CloudConfig())
    with pytest.raises(ValueError, match=r"CloudConfig.window=0: must be an integer number of frames in \[1, 1024\]"):
        CloudConfig(window=0)
    with pytest.raises(ValueError, match=r"MapConfig.cell_size=0.0: must be in \[0.01, 0.5\] m"):
        MapConfig(cell_size=0.0)
    with pytest.raises(ValueError, match=r"MapConfig.max_step=0.0: must be in \(0, 5\] m"):
        MapConfig(max_step=0.0)
    with pytest.raises(ValueError, match="MapConfig.size=64: must be at least"):
        update_map2d(init_map2d(MapConfig(size=64)), depth, oracle({"semantic": np.zeros(CAM.shape, np.int32), "depth": depth}),
                     jnp.zeros(3), CAM, MapConfig(size=64))
    with pytest.raises(ValueError, match="depth.shape"):
        update_map2d(m, np.zeros((5, 5), np.float32), np.zeros(CAM.shape + (14,)), jnp.zeros(3), CAM, MAP)


def test_lazy_reset_empties_the_map_and_stale_cells_never_return():
    cam = Camera(height=12, width=16, max_depth=2.0)
    cfg = MapConfig(size=160, cell_size=0.1, explored_range=2.0)
    depth = np.full(cam.shape, 1.5, np.float32)
    probs = oracle({"semantic": np.full(cam.shape, class_id("tv"), np.int32), "depth": depth})
    update = jax.jit(lambda m, x: update_map2d(m, depth, probs, jnp.asarray([x, 0.0, 0.0]), cam, cfg))
    m = update(init_map2d(cfg), -5.0)
    assert int(jnp.sum(m.grid[..., OBSTACLE] > 0)) > 0
    reset = jax.jit(reset_map2d)
    cleared = reset(m, jnp.asarray(True))
    assert int(jnp.sum(cleared.grid)) == 0 and int(jnp.sum(cleared.visited)) == 0
    assert int(jnp.sum(reset(m, jnp.asarray(False)).grid != m.grid)) == 0

    def episode(_, m):  # 255 one-step episodes far away from x = -5: the epoch comes round again
        return update(reset_map2d(m, jnp.asarray(True)), 5.0)

    m = jax.lax.fori_loop(0, 255, episode, m)
    assert int(m.epoch) == 1
    left = np.asarray(m.grid)[:, : cfg.size // 2 - 10]
    assert left.sum() == 0  # the sweep zeroed the first episode's cells before epoch 1 returned


def test_observation_counts_and_novelty_against_numpy():
    """n_i counts the frames that explored each cell (numpy's field-of-view reference), the
    novelty is sum_i A_i / sqrt(n_i), a frame seen again lowers it (R_n < 0) and a reset,
    lazy as the rest of the map, empties both."""
    cam = Camera(height=12, width=16, max_depth=2.0)
    cfg = MapConfig(size=96, cell_size=0.1, explored_range=2.0, count_observations=True)
    depth = np.full(cam.shape, 1.5, np.float32)
    probs = oracle({"semantic": np.full(cam.shape, class_id("tv"), np.int32), "depth": depth})
    update = jax.jit(lambda m, pose: update_map2d(m, depth, probs, pose, cam, cfg))
    poses = np.asarray([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.5, 0.2, 1.0], [-1.0, 0.5, 3.0], [0.0, 0.0, 0.0]],
                       np.float32)
    m, counts, novelty = init_map2d(cfg), np.zeros((cfg.size, cfg.size)), []
    assert init_map2d(MAP).counts.shape == (0, 0)          # off by default: nothing carried
    for pose in poses:
        m = update(m, jnp.asarray(pose))
        counts += _np_explored(depth, pose.astype(np.float64), cam, cfg)
        np.testing.assert_array_equal(np.asarray(m.observations), counts)
        want = cfg.cell_size ** 2 * np.sum(np.where(counts > 0, 1.0 / np.sqrt(np.maximum(counts, 1)), 0.0))
        np.testing.assert_allclose(float(m.novelty), want, rtol=1e-5)
        novelty.append(float(m.novelty))
    gains = np.diff(novelty)
    assert gains[0] < 0 and gains[1] > 0 and gains[3] < 0    # the same view again: R_n < 0; new cells: > 0
    cleared = reset_map2d(m, jnp.asarray(True))
    assert float(cleared.novelty) == 0.0 and int(jnp.sum(cleared.observations)) == 0
    again = update(cleared, jnp.asarray(poses[0]))
    np.testing.assert_array_equal(np.asarray(again.observations),
                                  _np_explored(depth, poses[0].astype(np.float64), cam, cfg))


def test_packed_storage_gives_the_reference_maps():
    """``packed_window`` (channels stored as 32-bit words, a wider word-aligned window) leaves
    the same grid, trajectory, counts and novelty as the byte layout at every step of random
    frames from every heading, near the map's edges and across a reset and the sweep; the
    crops agree, the window read is the grid where fresh, the channels round trip, and the
    word-level reads of one channel (the explorer's pooled layers) and clearing of class channels
    (the discriminator's zeroing) give the byte layout's; one trace per layout."""
    from ecl_jax.explorer.env import _pooled_layers
    from ecl_jax.mapping.map2d import clear_channels, read_layer

    cam = Camera(height=12, width=16, max_depth=2.0)
    rng = np.random.default_rng(3)
    steps = 10
    depth = rng.uniform(0.55, 2.0, (steps,) + cam.shape).astype(np.float32)
    depth[:, :2] = cam.max_depth  # rows that see nothing
    probs = rng.dirichlet(np.full(C + 1, 0.15), (steps,) + cam.shape).astype(np.float32)
    poses = np.stack([rng.uniform(-4.5, 4.5, steps), rng.uniform(-4.5, 4.5, steps), rng.uniform(-np.pi, np.pi, steps)],
                     -1).astype(np.float32)
    reset = np.arange(steps) == 6
    rejected = jnp.asarray(rng.uniform(size=(100, 100)) < 0.5)

    @functools.partial(jax.jit, static_argnums=1)
    @chex.assert_max_traces(n=2)  # one per layout
    def run(m, cfg):
        def body(m, x):
            d, p, pose, fresh = x
            m = update_map2d(reset_map2d(m, fresh), d, p, pose, cam, cfg)
            return m, (m.grid, m.visited, m.observations, m.novelty)
        return jax.lax.scan(body, m, (depth, probs, poses, reset))

    out = {}
    for packed in (False, True):
        cfg = MapConfig(size=100, cell_size=0.1, explored_range=2.0, count_observations=True, packed_window=packed)
        m, per_step = run(init_map2d(cfg), cfg)
        assert m.packed == packed and m.cells.dtype == (jnp.uint32 if packed else jnp.uint8)
        crop = egocentric_crop(m, cfg, size=24, scale=2)
        out[packed] = [np.asarray(x) for x in per_step] + [np.asarray(crop)]
        window = np.asarray(read_channels(m, jnp.asarray([37, 41]), (19, 23)))  # raw: stale cells unmasked
        fresh = np.asarray(m.stamp)[37:56, 41:64] == int(m.epoch)
        np.testing.assert_array_equal(np.where(fresh[..., None], window, 0), out[packed][0][-1, 37:56, 41:64])
        np.testing.assert_array_equal(np.asarray(with_channels(m, m.channels).cells), np.asarray(m.cells))
        for channel in (OBSTACLE, EXPLORED, FIRST_CLASS + 3):
            np.testing.assert_array_equal(np.asarray(read_layer(m, channel)), np.asarray(m.channels[..., channel]))
        cleared = clear_channels(m, rejected, FIRST_CLASS)
        out[packed] += [np.asarray(x) for x in _pooled_layers(m, 2)] + [np.asarray(cleared.grid)]
    for ref, got in zip(out[False], out[True]):
        np.testing.assert_array_equal(got, ref)
    grid = out[False][0]
    assert (grid[5, ..., OBSTACLE] > 0).sum() > 20 and (grid[5, ..., FIRST_CLASS:] > 0).sum() > 20
    assert (grid[6] > 0).sum() < (grid[5] > 0).sum()  # the reset emptied the map
