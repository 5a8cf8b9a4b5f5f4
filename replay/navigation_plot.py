"""The maze with the paths the robot took (``rfqd-rt navigate``'s PNG)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from rfqd_rt.config import ExperimentConfig
from rfqd_rt.maze import Maze
from rfqd_rt.planning import OccupancyGrid

__all__ = ["draw_navigation"]


def draw_navigation(
    maze: Maze, results: Sequence[Any], path: Path, *, title: str, config: ExperimentConfig
) -> Path:
    """Walls, the grid cells the robot's centre must avoid, start, goal and each trial's
    estimated path (``results``: :class:`scheduler.navigation.trials.TrialResult`)."""
    figure = Figure(figsize=(9.0, 6.5), dpi=110, layout="constrained")
    FigureCanvasAgg(figure)
    ax = figure.add_subplot()
    nav = config.navigation
    grid = OccupancyGrid.from_maze(
        maze, resolution_m=nav.grid_resolution_m, inflate_m=nav.robot_radius_m
    )
    extent = (grid.x0, grid.x0 + grid.blocked.shape[0] * grid.resolution_m,
              grid.y0, grid.y0 + grid.blocked.shape[1] * grid.resolution_m)  # fmt: skip
    ax.imshow(grid.blocked.T, origin="lower", extent=extent, cmap="Greys", alpha=0.18,
              vmin=0, vmax=1)  # fmt: skip
    for wall in maze.all_walls:
        ax.add_patch(Rectangle((wall.x_min, wall.y_min), wall.x_max - wall.x_min,
                               wall.y_max - wall.y_min, color="0.25"))  # fmt: skip
    colours = [f"C{k % 10}" for k in range(len(results))]
    for r, colour in zip(results, colours, strict=True):
        if r.path_xy:
            xy = np.array(r.path_xy)
            ax.plot(xy[:, 0], xy[:, 1], color=colour, linewidth=1.2,
                    label=f"trial {r.trial}: {'goal' if r.success else 'failed'} in {r.actions} "
                    f"actions, {r.collisions} collisions")  # fmt: skip
        if r.action_ends_xy:
            ends = np.array(r.action_ends_xy)
            ax.plot(ends[:, 0], ends[:, 1], ".", color=colour, markersize=5)
    ax.plot(maze.start.x_m, maze.start.y_m, "o", color="black", markersize=8, label="start")
    ax.add_patch(Circle(maze.goal, nav.goal_tolerance_m, color="tab:green", alpha=0.6,
                        label=f"goal ({nav.goal_tolerance_m * 100:.0f} cm)"))  # fmt: skip
    ax.set_xlim(maze.x_min - 0.1, maze.x_max + 0.1)
    ax.set_ylim(maze.y_min - 0.1, maze.y_max + 0.1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title, fontsize="medium")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small")
    figure.savefig(path)
    return path
