"""The agent's pinhole camera: resolution, field of view, mounting and pixel rays.

Conventions (all lengths in metres, angles in the agent's world frame of
:mod:`ecl_jax.scenes.house`: x east, y north, z up):

* **Agent pose** ``(x, y, yaw)``: yaw in radians about +z, 0 looks along +x,
  positive turns left (counter-clockwise seen from above).
* **Camera frame**: origin at ``(x, y, mount_height)``; axes *x forward, y left,
  z up*, i.e. the world frame turned by ``yaw`` about z (no pitch, no roll). The
  camera-to-world rotation is ``R = Rz(yaw)``.
* **Pixels**: row 0 is the top of the image, column 0 the left; pixel ``(i, j)``
  samples the ray through its centre ``(j + 0.5, i + 0.5)``. The ray has camera
  frame direction ``(1, u_j, v_i)`` with
  ``u_j = (1 - 2 (j + 0.5) / W) tan(hfov / 2)`` (left positive) and
  ``v_i = (1 - 2 (i + 0.5) / H) tan(vfov / 2)`` (up positive); pixels are square,
  so ``tan(vfov / 2) = tan(hfov / 2) H / W``.
* **Depth**: because the direction's forward component is 1, the ray parameter
  ``t`` of a hit ``c + t R (1, u, v)`` *is* its z-depth (distance along the
  optical axis). The raw ray length is ``t * sqrt(1 + u^2 + v^2)``.
* **Intrinsics** (OpenCV pinhole, pixel units, x right, y down):
  ``fx = fy = (W / 2) / tan(hfov / 2)``, ``cx = W / 2``, ``cy = H / 2``; a point
  at camera coordinates (forward f, left l, up h) projects to
  ``(cx - fx l / f, cy - fy h / f)`` in continuous pixel coordinates, whose
  integer parts are the column and row.
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

# Habitat's ObjectNav agent (SPEC section 1).
DEFAULT_HFOV_DEG = 79.0
DEFAULT_MOUNT_HEIGHT = 0.88
DEFAULT_MIN_DEPTH = 0.5
DEFAULT_MAX_DEPTH = 5.0
# Far plane (z-depth) of the raycaster; generated houses are at most 16 m a side.
DEFAULT_MAX_DISTANCE = 12.0


@dataclasses.dataclass(frozen=True)
class Camera:
    """A pinhole camera on the agent. Frozen and hashable: safe as a static argument.

    ``min_depth`` / ``max_depth`` clip the depth image (Habitat's 0.5-5.0 m);
    ``max_distance`` is the raycaster's far plane (z-depth): surfaces beyond it
    are not seen at all (class void, depth ``max_depth``). ``raw_distance``
    returns ray lengths instead of z-depth.
    """

    height: int = 128
    width: int = 128
    hfov_deg: float = DEFAULT_HFOV_DEG
    mount_height: float = DEFAULT_MOUNT_HEIGHT
    min_depth: float = DEFAULT_MIN_DEPTH
    max_depth: float = DEFAULT_MAX_DEPTH
    max_distance: float = DEFAULT_MAX_DISTANCE
    raw_distance: bool = False

    def __post_init__(self) -> None:
        if not (isinstance(self.height, int) and isinstance(self.width, int)) or self.height < 1 or self.width < 1:
            raise ValueError(f"Camera resolution {self.height}x{self.width}: height and width must be positive "
                             "integers")
        if not 1.0 <= self.hfov_deg <= 170.0:
            raise ValueError(f"Camera.hfov_deg={self.hfov_deg}: must be in [1, 170] degrees")
        if not 0.0 <= self.min_depth < self.max_depth:
            raise ValueError(f"Camera depth clip ({self.min_depth}, {self.max_depth}): need 0 <= min_depth < max_depth")
        if not self.max_distance > 0.0:
            raise ValueError(f"Camera.max_distance={self.max_distance}: must be positive")

    @property
    def shape(self) -> tuple[int, int]:
        return self.height, self.width

    @property
    def tan_half_hfov(self) -> float:
        return math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def tan_half_vfov(self) -> float:
        return self.tan_half_hfov * self.height / self.width

    @property
    def vfov_deg(self) -> float:
        return math.degrees(2.0 * math.atan(self.tan_half_vfov))

    def intrinsics(self) -> dict[str, float]:
        """OpenCV-style intrinsics in pixels (see the module docstring)."""
        f = 0.5 * self.width / self.tan_half_hfov
        return {"width": self.width, "height": self.height, "fx": f, "fy": f,
                "cx": 0.5 * self.width, "cy": 0.5 * self.height,
                "hfov_deg": self.hfov_deg, "vfov_deg": self.vfov_deg}

    def intrinsic_matrix(self) -> np.ndarray:
        """The 3x3 matrix K of :meth:`intrinsics`."""
        k = self.intrinsics()
        return np.array([[k["fx"], 0.0, k["cx"]], [0.0, k["fy"], k["cy"]], [0.0, 0.0, 1.0]])

    def pixel_tangents(self) -> tuple[np.ndarray, np.ndarray]:
        """(u, v), each (H, W) float64: camera-frame ray ``(1, u, v)`` of every pixel."""
        u = (1.0 - 2.0 * (np.arange(self.width) + 0.5) / self.width) * self.tan_half_hfov
        v = (1.0 - 2.0 * (np.arange(self.height) + 0.5) / self.height) * self.tan_half_vfov
        return np.broadcast_to(u[None, :], self.shape).copy(), np.broadcast_to(v[:, None], self.shape).copy()

    def ray_directions(self) -> np.ndarray:
        """(H, W, 3) float64 camera-frame directions ``(1, u, v)`` (forward component 1)."""
        u, v = self.pixel_tangents()
        return np.stack([np.ones_like(u), u, v], axis=-1)

    def ray_lengths(self) -> np.ndarray:
        """(H, W) float64: ``|(1, u, v)|``, ray length per unit of z-depth."""
        return np.linalg.norm(self.ray_directions(), axis=-1)


def camera_pose(camera: Camera, agent_pose):
    """Camera origin (3,) and camera-to-world rotation (3, 3) for ``agent_pose`` (x, y, yaw).

    Works on numpy and JAX inputs alike (returns JAX arrays for JAX input).
    """
    xp = np if isinstance(agent_pose, (np.ndarray, list, tuple)) else jnp
    pose = xp.asarray(agent_pose)
    c, s = xp.cos(pose[2]), xp.sin(pose[2])
    zero, one = xp.zeros_like(c), xp.ones_like(c)
    origin = xp.stack([pose[0], pose[1], xp.full_like(c, camera.mount_height)])
    rotation = xp.stack([xp.stack([c, -s, zero]), xp.stack([s, c, zero]), xp.stack([zero, zero, one])])
    return origin, rotation


def camera_json(camera: Camera, agent_pose) -> dict:
    """A JSON-ready description: intrinsics and the camera pose in the scene's world frame."""
    origin, rotation = camera_pose(camera, np.asarray(agent_pose, np.float64))
    # OpenCV camera axes (x right, y down, z forward) in the camera frame (forward, left, up).
    cv_axes = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    cam_to_world = np.eye(4)
    cam_to_world[:3, :3], cam_to_world[:3, 3] = rotation, origin
    cv_to_world = np.eye(4)
    cv_to_world[:3, :3], cv_to_world[:3, 3] = rotation @ cv_axes, origin
    return {
        "intrinsics": camera.intrinsics(),
        "K": camera.intrinsic_matrix().tolist(),
        "agent_pose": {"x": float(agent_pose[0]), "y": float(agent_pose[1]), "yaw": float(agent_pose[2])},
        "position": origin.tolist(),
        "camera_to_world": cam_to_world.tolist(),
        "camera_frame": "x forward, y left, z up (world frame: x east, y north, z up, metres)",
        "opencv_camera_to_world": cv_to_world.tolist(),
        "pixel_centers": "pixel (row i, column j) samples the ray through (j + 0.5, i + 0.5); row 0 is the top",
        "depth": ("ray length" if camera.raw_distance else "z-depth along the optical axis")
                 + f", metres, clipped to [{camera.min_depth}, {camera.max_depth}]; no hit -> {camera.max_depth}",
        "max_distance": camera.max_distance,
        "mount_height": camera.mount_height,
    }
