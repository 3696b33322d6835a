"""Drawing the Gymnasium environment: ``render_mode="rgb_array"`` and ``"human"``.

One matplotlib figure, two views of the world to scale: from above (x, y) and from the side (x, z),
with the ego's path so far, the goal, the ground (z = 0) and every active intruder at its true
radius. ``rgb_array`` draws on an Agg canvas and returns an ``H×W×3`` uint8 array; ``human``
shows the same figure in a matplotlib window (interactive mode), refreshed at ``fps``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from era.world.config import WorldConfig

_TYPE_COLOURS = ("tab:red", "tab:orange", "tab:gray")


class Renderer:
    """Draws one environment of a world state.

    Args:
        mode: ``rgb_array`` or ``human``.
        world: the world's settings (radii, ground).
        size: figure size in pixels (width, height).
    """

    def __init__(self, mode: str, world: WorldConfig, size: tuple[int, int] = (800, 720), fps: float = 20.0):
        self.mode, self.world, self.size, self.fps = mode, world, size, fps
        self.fig: Any = None
        self.trail: list[np.ndarray] = []

    def reset(self, state: Any) -> None:
        """Forget the path: a new episode starts at ``state``."""
        self.trail = [state.ego_pos[0].copy()]

    def step(self, state: Any) -> None:
        """Remember the ego's new position (called after every step)."""
        self.trail.append(state.ego_pos[0].copy())

    def _figure(self):
        if self.mode == "rgb_array":
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            fig = Figure(figsize=(self.size[0] / 100, self.size[1] / 100), dpi=100, layout="constrained")
            FigureCanvasAgg(fig)
            return fig
        import matplotlib.pyplot as plt

        plt.ion()  # without a display (the Agg backend) frames are drawn but no window shows
        return plt.figure(figsize=(self.size[0] / 100, self.size[1] / 100), dpi=100, layout="constrained")

    def _build(self) -> None:
        """The figure and its artists, made once; :meth:`draw` only updates them."""
        from matplotlib.collections import EllipseCollection
        from matplotlib.lines import Line2D
        from matplotlib.patches import Circle

        w = self.world
        self.fig = fig = self._figure()
        top, side = fig.subplots(2, 1, height_ratios=[3.0, 1.4])
        self.views = []
        for ax, (i, j), name in ((top, (0, 1), "y"), (side, (0, 2), "z")):
            path, = ax.plot([], [], color="tab:blue", lw=1.5)
            ego = EllipseCollection([2 * w.ego_radius], [2 * w.ego_radius], [0.0], units="xy", offsets=np.zeros((1, 2)),
                                    offset_transform=ax.transData, facecolors="tab:blue", zorder=5)
            intr = EllipseCollection([], [], [], units="xy", offsets=np.zeros((0, 2)), offset_transform=ax.transData,
                                     zorder=4)
            goal = Circle((0, 0), w.goal_radius, fill=False, color="tab:green", lw=1.5)
            ax.add_collection(ego)
            ax.add_collection(intr)
            ax.add_patch(goal)
            if name == "z":
                if w.ground:
                    ax.axhline(0.0, color="saddlebrown", lw=2)
                if w.ceiling is not None:
                    ax.axhline(w.ceiling, color="dimgray", lw=2)
            ax.set_aspect("equal", adjustable="box")
            ax.set_xlabel("x (m)")
            ax.set_ylabel(f"{name} (m)")
            ax.grid(alpha=0.25)
            self.views.append((ax, (i, j), path, ego, intr, goal))
        top.set_title("from above")
        side.set_title("from the side")
        handles = [Line2D([], [], color="tab:blue", lw=1.5, marker="o", label="ego and its path"),
                   Line2D([], [], color="tab:green", marker="o", ls="", mfc="none", label="goal"),
                   *(Line2D([], [], color=c, marker="o", ls="", label=n)
                     for c, n in zip(_TYPE_COLOURS, ("drone", "bird", "static"))),
                   Line2D([], [], color="saddlebrown", lw=2, label="ground (z = 0)")]
        fig.legend(handles=handles, loc="outside lower center", ncols=6, fontsize=8, frameon=False)

    def draw(self, state: Any) -> np.ndarray | None:
        """Draw environment 0 of ``state``; an ``H×W×3`` uint8 array in ``rgb_array`` mode."""
        if self.fig is None:
            self._build()
        ego, goal = state.ego_pos[0], state.goal[0]
        path = np.array(self.trail) if self.trail else ego[None]
        active = state.active[0]
        pos, kind, radius = state.intr_pos[0][active], state.intr_type[0][active], state.intr_radius[0][active]
        lo = np.minimum(path.min(0), goal) - 6.0
        hi = np.maximum(path.max(0), goal) + 6.0
        colours = [_TYPE_COLOURS[int(k)] if 0 <= int(k) < 3 else "black" for k in kind]
        for ax, (i, j), line, ego_c, intr_c, goal_p in self.views:
            line.set_data(path[:, i], path[:, j])
            ego_c.set_offsets([[ego[i], ego[j]]])
            intr_c.set_offsets(pos[:, [i, j]] if len(pos) else np.zeros((0, 2)))
            intr_c.set_widths(2 * radius)
            intr_c.set_heights(2 * radius)
            intr_c.set_angles(np.zeros(len(radius)))
            intr_c.set_facecolor(colours)
            goal_p.center = (goal[i], goal[j])
            ax.set_xlim(lo[0], hi[0])
            ax.set_ylim((lo[1], hi[1]) if j == 1 else (min(-1.0, lo[2]), max(hi[2], 10.0)))
        self.fig.suptitle(f"era/UAVAvoid-v0: t = {float(state.time[0]):.2f} s, {int(active.sum())} intruders, "
                          f"goal {float(np.linalg.norm(goal - ego)):.1f} m away", fontsize=10)
        if self.mode == "rgb_array":
            self.fig.canvas.draw()
            self.fig.set_layout_engine("none")  # laid out once: later frames only redraw
            return np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()
        import matplotlib.pyplot as plt

        self.fig.canvas.draw_idle()
        plt.pause(1.0 / self.fps)
        self.fig.set_layout_engine("none")
        return None

    def close(self) -> None:
        if self.fig is not None and self.mode == "human":
            import matplotlib.pyplot as plt

            plt.close(self.fig)
        self.fig = None
