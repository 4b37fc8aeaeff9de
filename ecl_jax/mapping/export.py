"""Looking at the maps: M3D as a PLY point cloud (trimesh), M2D as a coloured image.

    save_cloud_ply(cloud, "m3d.ply")                 # a PointCloud, CloudWindow or FramePoints
    save_map2d_png(map2d, map_cfg, "m2d.png")       # or map2d_image(...) for a notebook
    cloud_to_trimesh(cloud).show()                   # in a notebook

Colours are the class table's (:data:`ecl_jax.scenes.classes.CLASS_COLORS`). The PLY
vertices hold rgba (the most probable class), plus the properties ``label``
(object-class index), ``confidence`` (its probability) and ``p_<class>`` for every
class. Batched inputs: pass one environment (``jax.tree.map(lambda x: x[i], m)``).
"""

from __future__ import annotations

import os

import numpy as np

from ecl_jax.mapping.cloud import CloudWindow, FramePoints, PointCloud
from ecl_jax.mapping.config import MapConfig
from ecl_jax.mapping.map2d import EXPLORED, FIRST_CLASS, OBSTACLE, Map2D
from ecl_jax.scenes.classes import CLASS_COLORS, OBJECT_CATEGORIES

UNEXPLORED_RGB = (255, 255, 255)
EXPLORED_RGB = (225, 225, 225)
OBSTACLE_RGB = (110, 110, 110)
TRAJECTORY_RGB = (20, 20, 20)
AGENT_RGB = (255, 0, 0)


def _object_colors(num_classes: int) -> np.ndarray:
    names = OBJECT_CATEGORIES[:num_classes]
    return np.array([CLASS_COLORS[n] for n in names] + [(128, 128, 128)] * (num_classes - len(names)), np.uint8)


def _points(cloud) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(cloud, CloudWindow):
        cloud = FramePoints(xyz=np.asarray(cloud.xyz).reshape(-1, 3),
                            probs=np.asarray(cloud.probs).reshape(-1, cloud.probs.shape[-1]),
                            valid=(np.asarray(cloud.valid) & (np.asarray(cloud.stamp) >= 0)[:, None]).reshape(-1))
    if not isinstance(cloud, (PointCloud, FramePoints)):
        raise ValueError(f"cloud of type {type(cloud).__name__}: must be a PointCloud, CloudWindow or FramePoints")
    xyz, probs, valid = np.asarray(cloud.xyz), np.asarray(cloud.probs), np.asarray(cloud.valid)
    if xyz.ndim != 2:
        raise ValueError(f"cloud.xyz.shape={xyz.shape}: pass one environment's cloud, (Q, 3)")
    return xyz[valid].astype(np.float64), probs[valid].astype(np.float64)


def cloud_to_trimesh(cloud):
    """A ``trimesh.PointCloud`` of the valid points, coloured by their most probable class."""
    import trimesh

    xyz, probs = _points(cloud)
    return trimesh.PointCloud(xyz, colors=_rgba(probs))


def _rgba(probs: np.ndarray) -> np.ndarray:
    label = probs.argmax(axis=1) if len(probs) else np.zeros(0, np.int64)
    rgb = _object_colors(probs.shape[1])[label]
    return np.concatenate([rgb, np.full((len(rgb), 1), 255, np.uint8)], axis=1)


def _ply_mesh(cloud):
    """A face-less ``trimesh.Trimesh`` (trimesh's PLY writer keeps vertex properties only on meshes)."""
    import trimesh

    xyz, probs = _points(cloud)
    c = probs.shape[1]
    label = probs.argmax(axis=1) if len(probs) else np.zeros(0, np.int64)
    pc = trimesh.Trimesh(vertices=xyz, faces=np.zeros((0, 3), np.int64), vertex_colors=_rgba(probs), process=False)
    pc.vertex_attributes["label"] = label.astype(np.int32)
    pc.vertex_attributes["confidence"] = (probs.max(axis=1) if len(probs) else np.zeros(0)).astype(np.float32)
    names = OBJECT_CATEGORIES[:c] + tuple(f"class{k}" for k in range(len(OBJECT_CATEGORIES), c))
    for k, name in enumerate(names):
        pc.vertex_attributes[f"p_{name}"] = probs[:, k].astype(np.float32)
    return pc


def save_cloud_ply(cloud, path: str) -> str:
    """Writes the valid points of ``cloud`` as a binary PLY; returns ``path``."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    _ply_mesh(cloud).export(path, file_type="ply")
    return path


def map2d_image(m: Map2D, cfg: MapConfig, crop: bool = True, margin: int = 10, min_prob: float = 0.5,
                agent_radius: int = 3) -> np.ndarray:
    """(H, W, 3) uint8 picture of one environment's map, +y up and +x right.

    White unexplored, light grey explored, dark grey obstacles, class colours where a
    class channel is at least ``min_prob`` (the largest one), the trajectory in black,
    the agent as a red disc. ``crop`` trims to the explored area plus ``margin`` cells.
    """
    grid = np.asarray(m.grid)
    if grid.ndim != 3 or grid.shape[:2] != (cfg.size, cfg.size) or grid.shape[2] != cfg.num_channels:
        raise ValueError(f"map grid shape {grid.shape}: must be (size, size, K) = "
                         f"({cfg.size}, {cfg.size}, {cfg.num_channels}); pass one environment's map")
    pose = np.asarray(m.pose)
    agent = (int(np.floor(pose[1] / cfg.cell_size)) + cfg.size // 2, int(np.floor(pose[0] / cfg.cell_size)) + cfg.size // 2)
    return layers_image(grid, np.asarray(m.visited), agent, crop=crop, margin=margin, min_prob=min_prob,
                        agent_radius=agent_radius)[::-1].copy()  # row 0 at the top is +y


def layers_image(grid: np.ndarray, visited: np.ndarray, agent=None, crop: bool = False, margin: int = 10,
                 min_prob: float = 0.5, agent_radius: int = 3) -> np.ndarray:
    """(H, W, 3) uint8 colours of map layers ``grid`` (H, W, K) uint8 and ``visited`` (H, W)
    in their own row order (e.g. an :func:`~ecl_jax.mapping.map2d.egocentric_crop` times 255);
    ``agent`` (i, j) is drawn as a red disc."""
    grid, visited = np.asarray(grid), np.asarray(visited)
    h, w, k = grid.shape
    img = np.empty((h, w, 3), np.uint8)
    img[:] = UNEXPLORED_RGB
    img[grid[..., EXPLORED] > 0] = EXPLORED_RGB
    img[grid[..., OBSTACLE] > 0] = OBSTACLE_RGB
    cls = grid[..., FIRST_CLASS:]
    best = cls.argmax(axis=-1)
    strong = cls.max(axis=-1) >= round(min_prob * 255)
    img[strong] = _object_colors(k - FIRST_CLASS)[best[strong]]
    img[visited > 0] = TRAJECTORY_RGB
    if agent is not None:
        ii, jj = np.ogrid[:h, :w]
        img[(ii - agent[0]) ** 2 + (jj - agent[1]) ** 2 <= agent_radius ** 2] = AGENT_RGB
    if crop:
        seen = (grid[..., EXPLORED] > 0) | (grid[..., OBSTACLE] > 0) | (visited > 0)
        rows, cols = np.nonzero(seen)
        if rows.size:
            r0, r1 = max(rows.min() - margin, 0), min(rows.max() + margin + 1, h)
            c0, c1 = max(cols.min() - margin, 0), min(cols.max() + margin + 1, w)
            img = img[r0:r1, c0:c1]
    return img


def save_map2d_png(m: Map2D, cfg: MapConfig, path: str, **kwargs) -> str:
    """Writes :func:`map2d_image` as a PNG (pillow); returns ``path``."""
    from PIL import Image

    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    Image.fromarray(map2d_image(m, cfg, **kwargs)).save(path)
    return path


def legend() -> dict[str, tuple[int, int, int]]:
    """Colour of every map layer and class, for figure legends."""
    out = {"unexplored": UNEXPLORED_RGB, "explored": EXPLORED_RGB, "obstacle": OBSTACLE_RGB,
           "trajectory": TRAJECTORY_RGB, "agent": AGENT_RGB}
    out.update({name: CLASS_COLORS[name] for name in OBJECT_CATEGORIES})
    return out


def export_maps(info: dict, map_cfg: MapConfig, out_dir: str, prefix: str = "", crop_size: int = 128,
                crop_scale: int = 2) -> dict[str, str]:
    """Writes one environment's maps from a :class:`MappingWrapper` state's ``info``:
    ``<prefix>m2d.png`` (whole map), ``<prefix>m2d_crop.png`` (egocentric crop, heading
    up), ``<prefix>m3d.ply`` (the fused cloud, or the window's raw points) and
    ``<prefix>m3d_window.ply`` (raw window points; neither without M3D). Returns the paths by name."""
    from PIL import Image

    from ecl_jax.mapping.cloud import fused_cloud
    from ecl_jax.mapping.map2d import egocentric_crop

    os.makedirs(out_dir, exist_ok=True)
    out = {"m2d": save_map2d_png(info["map2d"], map_cfg, os.path.join(out_dir, f"{prefix}m2d.png"))}
    crop = (np.asarray(egocentric_crop(info["map2d"], map_cfg, crop_size, crop_scale)) * 255).round().astype(np.uint8)
    path = os.path.join(out_dir, f"{prefix}m2d_crop.png")
    centre = (crop_size // 2, crop_size // 2)
    Image.fromarray(layers_image(crop[..., :-1], crop[..., -1], centre, agent_radius=2)).save(path)
    out["m2d_crop"] = path
    if "map3d" not in info:  # a wrapper without M3D (MappingWrapper.with_cloud(False))
        return out
    cloud = info.get("cloud")
    if cloud is None:
        from ecl_jax.mapping.config import CloudConfig

        window = info["map3d"]
        cloud = fused_cloud(window, CloudConfig(points_per_frame=window.xyz.shape[1], window=window.xyz.shape[0],
                                                num_classes=window.probs.shape[-1]))
    out["m3d"] = save_cloud_ply(cloud, os.path.join(out_dir, f"{prefix}m3d.ply"))
    out["m3d_window"] = save_cloud_ply(info["map3d"], os.path.join(out_dir, f"{prefix}m3d_window.ply"))
    return out
