"""On-device semantic mapping: the 2-D map M2D, the 3-D point cloud M3D, its
neighbour query, an environment wrapper that keeps both, and export.

    from ecl_jax.mapping import MapConfig, CloudConfig, MappingWrapper
    env = MappingWrapper(AutoResetWrapper(ObjectNavEnv(pool, episodes)), make_segmenter("noisy"))
    m2 = update_map2d(m2, obs["depth"], probs, obs["pose"], camera, MapConfig())
    window = update_window(window, obs["depth"], probs, obs["pose"], key, camera, CloudConfig())
    cloud = fused_cloud(window, CloudConfig())          # voxel max-fusion, Q = 512 h slots
    nb = knn_grid(cloud.xyz, cloud.valid, 8)            # exact 8 nearest neighbours

Representations and frames: :mod:`ecl_jax.mapping.map2d`, :mod:`ecl_jax.mapping.cloud`.
"""

from ecl_jax.mapping.cloud import (
    CloudWindow,
    FramePoints,
    PointCloud,
    frame_points,
    fuse,
    fused_cloud,
    init_window,
    last_frames,
    local_cloud,
    push_frame,
    reset_window,
    update_window,
)
from ecl_jax.mapping.config import CloudConfig, MapConfig, covering_size, map_size_for
from ecl_jax.mapping.export import (
    cloud_to_trimesh,
    export_maps,
    layers_image,
    map2d_image,
    save_cloud_ply,
    save_map2d_png,
)
from ecl_jax.mapping.map2d import (
    EXPLORED,
    FIRST_CLASS,
    OBSTACLE,
    Map2D,
    as_float,
    check_map_covers,
    egocentric_crop,
    init_map2d,
    read_channels,
    required_size,
    reset_map2d,
    to_cell,
    update_map2d,
    view_window,
    with_channels,
)
from ecl_jax.mapping.neighbours import Neighbours, knn, knn_brute, knn_grid
from ecl_jax.mapping.projection import camera_points, map_points
from ecl_jax.mapping.wrapper import MappingWrapper, wrap_for_training_with_maps

__all__ = [
    "EXPLORED", "FIRST_CLASS", "OBSTACLE",
    "CloudConfig", "CloudWindow", "FramePoints", "Map2D", "MapConfig", "MappingWrapper", "Neighbours", "PointCloud",
    "as_float", "camera_points", "check_map_covers", "cloud_to_trimesh", "covering_size", "egocentric_crop",
    "export_maps", "frame_points", "fuse", "layers_image", "view_window",
    "fused_cloud", "init_map2d", "init_window", "knn", "knn_brute", "knn_grid", "last_frames", "local_cloud",
    "map2d_image", "map_points", "map_size_for", "push_frame", "read_channels", "required_size", "reset_map2d", "reset_window",
    "save_cloud_ply", "save_map2d_png", "to_cell", "update_map2d", "update_window", "with_channels",
    "wrap_for_training_with_maps",
]
