"""Top-down previews of houses for a person to look at (matplotlib, PNG)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.patches as mpatches  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ecl_jax.scenes.classes import CLASS_NAMES, color_table  # noqa: E402
from ecl_jax.scenes.config import HouseConfig  # noqa: E402
from ecl_jax.scenes.house import House  # noqa: E402
from ecl_jax.scenes.navigation import geom_footprints  # noqa: E402


def _patch(fp, color):
    if fp.kind == "circle":
        return mpatches.Circle((fp.x, fp.y), fp.half[0], color=color, lw=0)
    hx, hy = fp.half
    c, s = np.cos(fp.yaw), np.sin(fp.yaw)
    corner = (fp.x - c * hx + s * hy, fp.y - s * hx - c * hy)
    return mpatches.Rectangle(corner, 2 * hx, 2 * hy, angle=np.degrees(fp.yaw), color=color, lw=0)


def plot_house(house: House, cfg: "HouseConfig | None" = None, navigable: "np.ndarray | None" = None,
               grid_origin: "np.ndarray | None" = None, ax=None, title: "str | None" = None):
    """Draws ``house`` from above: navigable cells, walls and furniture by class."""
    cfg = cfg or HouseConfig()
    colors = np.asarray(color_table(), np.float64) / 255.0
    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(8, 7))
    if navigable is not None:
        h, w = navigable.shape
        ox, oy = grid_origin
        extent = (ox, ox + w * cfg.cell_size, oy, oy + h * cfg.cell_size)
        ax.imshow(np.where(navigable, 1.0, np.nan), origin="lower", extent=extent, cmap="Greens",
                  vmin=0, vmax=4, interpolation="nearest")
    present = set()
    footprints = sorted(geom_footprints(house, agent_height=10.0), key=lambda f: house.geom_pos[f.geom, 2])
    for fp in footprints:
        cid = int(house.geom_class[fp.geom])
        if CLASS_NAMES[cid] == "ceiling":
            continue
        ax.add_patch(_patch(fp, colors[cid]))
        present.add(cid)
    for k, room in enumerate(house.rooms):
        ax.text(*room.center, f"{k}:{room.room_type}", ha="center", va="center", fontsize=7, alpha=0.7)
    xmin, ymin, xmax, ymax = house.bounds
    ax.set_xlim(xmin - 0.5, xmax + 0.5)
    ax.set_ylim(ymin - 0.5, ymax + 0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or f"house seed {house.seed}: {len(house.rooms)} rooms, {len(house.objects)} objects")
    handles = [mpatches.Patch(color=colors[c], label=CLASS_NAMES[c]) for c in sorted(present)]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    return ax


def save_preview(path: str, house: House, cfg: "HouseConfig | None" = None, navigable=None, grid_origin=None) -> None:
    """Writes the top-down preview of ``house`` to ``path`` (PNG)."""
    fig, ax = plt.subplots(figsize=(8, 7))
    plot_house(house, cfg, navigable, grid_origin, ax=ax)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
