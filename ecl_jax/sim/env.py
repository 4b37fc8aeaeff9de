"""The ObjectNav environment on MJX scenes, with brax's ``Env`` interface.

One environment instance is written plainly; ``brax.envs.wrappers.training.VmapWrapper``
(or :func:`ecl_jax.sim.wrappers.wrap_for_training`) batches it, and every instance
draws its own scene of the pool through its episode.

Task (SPEC section 1): actions STOP, MOVE_FORWARD 0.25 m, TURN_LEFT 30 deg,
TURN_RIGHT 30 deg; 500 steps; success when the agent calls STOP inside the goal
category's success region (navigable cells within 1.0 m of an instance, i.e.
geodesic distance 0 to it) **and** at least ``min_visible_pixels`` pixels of the
goal category are in the current semantic frame (this is how "visible from the
agent's position" is decided). Metrics per episode: success, SPL =
S * l_opt / max(l_opt, l_agent), DTS (geodesic distance to the success region
at the end), path length, steps, collisions.

Privileged information (ground-truth geodesic distance to the goal) is in
``info['privileged_goal_distance']`` for shaped rewards and metrics; policies
must not read it.

Observations: ``rgb`` (H, W, 3) uint8, ``depth`` (H, W, 1) float32 m, ``semantic`` (H, W)
int32 ground-truth class ids (for segmenter models), ``pose`` (3,) relative to the episode
start, ``goal`` () int32. With ``EnvConfig.privileged_obs`` also the entries a simulated
segmenter needs to make the same mistake on the same object seen from the same place
(:func:`~ecl_jax.perception.segmenter.make_persistent_segmenter`), all **privileged**
(ground truth or the world frame; policies must not read them): ``instance`` (H, W) int32
ground-truth instance ids (0 structure and void), ``world_pose`` (3,) float32 x, y (m),
yaw (rad) in the scene's world frame, ``ray_yaw`` (W,) float32 the world-frame azimuth
(rad) of each pixel column's rays, and ``scene`` () int32 the scene's index in the pool.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State
from flax import struct

from ecl_jax.render.camera import Camera
from ecl_jax.scenes.classes import goal_class_ids
from ecl_jax.scenes.pool import ScenePool
from ecl_jax.sim import motion
from ecl_jax.sim.episodes import EpisodeSet, check_episodes


PRIVILEGED_OBS: tuple[str, ...] = ("instance", "world_pose", "ray_yaw", "scene")  # see the module docstring


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """ObjectNav task settings (lengths in metres, angles in degrees)."""

    height: int = 128
    width: int = 128
    hfov_deg: float = 79.0
    camera_height: float = 0.88
    agent_radius: float = 0.18
    agent_height: float = 1.2
    forward_step: float = 0.25
    turn_angle_deg: float = 30.0
    collision_substeps: int = 5
    max_steps: int = 500
    min_visible_pixels: int = 16
    success_reward: float = 2.5
    progress_reward_scale: float = 1.0
    slack_reward: float = -0.001
    privileged_obs: bool = False

    def __post_init__(self) -> None:
        def fail(field, allowed):
            raise ValueError(f"EnvConfig.{field}={getattr(self, field)!r}: {allowed}")

        for field in ("height", "width", "max_steps", "collision_substeps"):
            if not isinstance(getattr(self, field), int) or getattr(self, field) < 1:
                fail(field, "must be a positive integer")
        if not 0.0 < self.forward_step <= 1.0:
            fail("forward_step", "must be in (0, 1] m")
        if self.forward_step / self.collision_substeps > 0.05:
            fail("collision_substeps", f"must make sub-steps of at most 0.05 m (forward_step={self.forward_step})")
        if not 0.0 < self.turn_angle_deg < 180.0:
            fail("turn_angle_deg", "must be in (0, 180) degrees")
        if not 0.05 <= self.agent_radius <= 0.5:
            fail("agent_radius", "must be in [0.05, 0.5] m")
        if not 0 <= self.min_visible_pixels <= self.height * self.width:
            fail("min_visible_pixels", f"must be in [0, height*width={self.height * self.width}]")

    @property
    def camera(self) -> Camera:
        return Camera(height=self.height, width=self.width, hfov_deg=self.hfov_deg, mount_height=self.camera_height)


@struct.dataclass
class AgentState:
    """Per-environment task state (the ``pipeline_state`` of brax's ``State``).

    Positions in metres, angles in radians, world frame of the scene.
    """

    scene: jax.Array  # () int32
    episode: jax.Array  # () int32, index in the episode set
    xy: jax.Array  # (2,)
    yaw: jax.Array  # ()
    start: jax.Array  # (3,) x, y, yaw at the episode start
    goal: jax.Array  # () int32 goal category index
    optimal_length: jax.Array  # () l_opt, metres
    steps: jax.Array  # () int32
    path_length: jax.Array  # () metres
    collisions: jax.Array  # () int32
    goal_distance: jax.Array  # () privileged geodesic distance to the success region


def lookup_distance(field: jax.Array, origin: jax.Array, cell_size: float, xy: jax.Array) -> jax.Array:
    """Geodesic distance (m) at ``xy`` from a grid ``field`` (H, W): the best of the
    3x3 cells around it, each plus the straight distance to its centre."""
    h, w = field.shape
    j = jnp.floor((xy[0] - origin[0]) / cell_size).astype(jnp.int32)
    i = jnp.floor((xy[1] - origin[1]) / cell_size).astype(jnp.int32)
    di, dj = jnp.meshgrid(jnp.arange(-1, 2), jnp.arange(-1, 2), indexing="ij")
    ii, jj = jnp.clip(i + di, 0, h - 1), jnp.clip(j + dj, 0, w - 1)
    centers = jnp.stack([origin[0] + (jj + 0.5) * cell_size, origin[1] + (ii + 0.5) * cell_size], -1)
    offset = jnp.linalg.norm(centers - xy, axis=-1)
    return jnp.min(field[ii, jj] + offset)


class ObjectNavEnv(Env):
    """ObjectNav in a pool of MJX scenes; one instance, batch with ``VmapWrapper``."""

    def __init__(self, pool: ScenePool, episodes: EpisodeSet, config: "EnvConfig | None" = None,
                 render_config=None):
        from ecl_jax.render import make_renderer

        self.pool = pool
        self.episodes = episodes
        self.config = config or EnvConfig()
        check_episodes(episodes, pool)
        self.camera = self.config.camera
        self.render_config = render_config
        self._render = make_renderer(self.camera, pool.geometry.geom_type, render_config)
        self._footprints = jax.vmap(lambda g: motion.scene_footprints(g, self.config.agent_height))(pool.geometry)
        self._goal_class = jnp.asarray(goal_class_ids(), jnp.int32)
        self._turn = float(np.radians(self.config.turn_angle_deg))
        u, _ = self.camera.pixel_tangents()
        self._column_bearing = jnp.asarray(np.arctan(u[0]), jnp.float32)  # (W,) rad, left positive

    # brax Env API ---------------------------------------------------------
    @property
    def observation_size(self):
        c = self.config
        sizes = {"rgb": (c.height, c.width, 3), "depth": (c.height, c.width, 1), "semantic": (c.height, c.width),
                 "pose": (3,), "goal": ()}
        if c.privileged_obs:
            sizes.update(instance=(c.height, c.width), world_pose=(3,), ray_yaw=(c.width,), scene=())
        return sizes

    @property
    def action_size(self) -> int:
        return motion.NUM_ACTIONS

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def region_tolerance(self) -> float:
        """Metres: the agent is inside the success region when its geodesic distance to it is at
        most this (three quarters of a navigation cell, for the distance field's rounding)."""
        return 0.75 * self.pool.navigation.cell_size

    def reset(self, rng: jax.Array) -> State:
        """Starts a random episode of the set."""
        index = jax.random.randint(rng, (), 0, self.episodes.num_episodes)
        return self.reset_to(index)

    def reset_to(self, episode_index, rng: "jax.Array | None" = None) -> State:
        """Starts episode ``episode_index`` of the set (a traced int is fine).

        ``rng`` is unused here (the episode fixes everything); wrappers that need
        randomness at a reset (segmenters) take it through the same signature.
        """
        if not isinstance(episode_index, jax.core.Tracer):
            idx = int(np.asarray(episode_index))
            if not 0 <= idx < self.episodes.num_episodes:
                raise ValueError(f"episode index {idx} outside 0..{self.episodes.num_episodes - 1}")
        agent = self.initial_agent(episode_index)
        obs, _ = self.observe(agent)
        zero = jnp.zeros((), jnp.float32)
        metrics = {name: zero for name in self.metric_names}
        info = self._info(agent, success=jnp.zeros((), bool), collided=jnp.zeros((), bool),
                          invalid_action=jnp.zeros((), bool), truncation=zero)
        return State(pipeline_state=agent, obs=obs, reward=zero, done=zero, metrics=metrics, info=info)

    def step(self, state: State, action: jax.Array) -> State:
        """One action; the episode ends on STOP or after ``max_steps``."""
        agent, reward, done, terms, flags = self.transition(state.pipeline_state, action)
        obs, _ = self.observe(agent)
        return self.finish_step(state, agent, reward, done, terms, flags, agent, obs)

    def finish_step(self, state: State, agent: AgentState, reward, done, terms, flags, shown: AgentState,
                    obs) -> State:
        """Judges success and assembles the next ``State``.

        ``agent`` is the moved agent (whose episode may have ended), ``shown`` the one
        whose frame ``obs`` is (the same, or a fresh episode's after an auto-reset).
        STOP does not move the agent, so the frame it stops on is ``state.obs``.
        """
        success = flags["stop"] & flags["in_region"] & self.goal_visible(agent, state.obs["semantic"])
        reward = reward + self.config.success_reward * success
        metrics = self._episode_metrics(agent, success, terms)
        info = self._info(shown, success=success, collided=flags["collided"],
                          invalid_action=flags["invalid_action"], truncation=flags["truncation"])
        info.update({k: v for k, v in state.info.items() if k not in info})
        return state.replace(pipeline_state=shown, obs=obs, reward=reward, done=done, metrics=metrics, info=info)

    # Pieces, reused by the auto-reset wrapper ------------------------------
    metric_names = ("success", "spl", "dts", "path_length", "steps", "collisions", "optimal_length",
                    "reward/progress", "reward/slack", "reward/success")

    def initial_agent(self, episode_index) -> AgentState:
        ep = self.episodes.episode(episode_index)
        agent = AgentState(scene=ep.scene, episode=jnp.asarray(episode_index, jnp.int32), xy=ep.start[:2],
                           yaw=ep.start[2], start=ep.start, goal=ep.goal, optimal_length=ep.optimal_length,
                           steps=jnp.zeros((), jnp.int32), path_length=jnp.zeros((), jnp.float32),
                           collisions=jnp.zeros((), jnp.int32), goal_distance=jnp.zeros((), jnp.float32))
        return agent.replace(goal_distance=self._goal_distance(agent))

    def transition(self, agent: AgentState, action: jax.Array):
        """Moves the agent: (agent', reward without the success bonus, done, metrics, flags)."""
        cfg = self.config
        action = jnp.asarray(action, jnp.int32)
        invalid = (action < 0) | (action >= motion.NUM_ACTIONS)
        footprints = jax.tree.map(lambda x: x[agent.scene], self._footprints)
        forward_xy, blocked = motion.move_forward(footprints, agent.xy, agent.yaw, cfg.forward_step,
                                                  cfg.agent_radius, cfg.collision_substeps)
        is_forward = action == motion.MOVE_FORWARD
        xy = jnp.where(is_forward, forward_xy, agent.xy)
        turn = jnp.where(action == motion.TURN_LEFT, self._turn, jnp.where(action == motion.TURN_RIGHT, -self._turn, 0.0))
        yaw = motion.wrap_angle(agent.yaw + turn)
        collided = is_forward & blocked
        moved = agent.replace(xy=xy, yaw=yaw, steps=agent.steps + 1,
                              path_length=agent.path_length + jnp.linalg.norm(xy - agent.xy),
                              collisions=agent.collisions + collided.astype(jnp.int32))
        distance = self._goal_distance(moved)
        moved = moved.replace(goal_distance=distance)
        stop = action == motion.STOP
        out_of_time = moved.steps >= cfg.max_steps
        done = stop | out_of_time | invalid
        progress = jnp.where(jnp.isfinite(distance) & jnp.isfinite(agent.goal_distance),
                             agent.goal_distance - distance, 0.0)
        terms = {"reward/progress": cfg.progress_reward_scale * progress,
                 "reward/slack": jnp.asarray(cfg.slack_reward, jnp.float32)}
        reward = terms["reward/progress"] + terms["reward/slack"]
        flags = {"stop": stop, "in_region": distance <= self.region_tolerance,
                 "collided": collided, "invalid_action": invalid,
                 "truncation": (out_of_time & ~stop).astype(jnp.float32)}
        return moved, reward, done.astype(jnp.float32), terms, flags

    def observe(self, agent: AgentState):
        """Renders the agent's view: (observation dict, renderer frame)."""
        geometry = jax.tree.map(lambda x: x[agent.scene], self.pool.geometry)
        pose = jnp.concatenate([agent.xy, agent.yaw[None]])
        frame = self._render(geometry, pose)
        c, s = jnp.cos(agent.start[2]), jnp.sin(agent.start[2])
        d = agent.xy - agent.start[:2]
        relative = jnp.stack([c * d[0] + s * d[1], -s * d[0] + c * d[1], motion.wrap_angle(agent.yaw - agent.start[2])])
        obs = {"rgb": frame.rgb, "depth": frame.depth[..., None], "semantic": frame.semantic,
               "pose": relative.astype(jnp.float32), "goal": agent.goal}
        if self.config.privileged_obs:
            obs.update(instance=frame.instance, world_pose=pose.astype(jnp.float32),
                       ray_yaw=motion.wrap_angle(agent.yaw + self._column_bearing), scene=agent.scene)
        return obs, frame

    # Helpers ---------------------------------------------------------------
    def _goal_distance(self, agent: AgentState) -> jax.Array:
        nav = self.pool.navigation
        field = nav.goal_distance[agent.scene, agent.goal]
        return lookup_distance(field, nav.grid_origin[agent.scene], nav.cell_size, agent.xy)

    def goal_visible(self, agent: AgentState, semantic: jax.Array) -> jax.Array:
        """At least ``min_visible_pixels`` goal-category pixels in ``semantic`` (H, W)."""
        pixels = jnp.sum(semantic == self._goal_class[agent.goal])
        return pixels >= self.config.min_visible_pixels

    def _episode_metrics(self, agent, success, terms):
        l_opt = agent.optimal_length
        spl = success * l_opt / jnp.maximum(jnp.maximum(l_opt, agent.path_length), 1e-6)
        out = {"success": success.astype(jnp.float32), "spl": spl.astype(jnp.float32),
               "dts": jnp.where(jnp.isfinite(agent.goal_distance), agent.goal_distance, -1.0),
               "path_length": agent.path_length, "steps": agent.steps.astype(jnp.float32),
               "collisions": agent.collisions.astype(jnp.float32), "optimal_length": l_opt}
        out.update(terms)
        out["reward/success"] = self.config.success_reward * success.astype(jnp.float32)
        return out

    def _info(self, agent, success, collided, invalid_action, truncation):
        return {"privileged_goal_distance": agent.goal_distance, "success": success, "collision": collided,
                "invalid_action": invalid_action, "truncation": jnp.asarray(truncation, jnp.float32),
                "steps": agent.steps.astype(jnp.float32)}
