"""Paths through a maze: an occupancy grid inflated by the robot's radius, and A* on it (pure).

:class:`OccupancyGrid` rasterises the maze's walls (and everything outside the arena) at
``resolution_m``, then grows them by ``inflate_m`` (the robot's radius) with a Euclidean
distance transform, so that a free cell is one the robot's centre may occupy without
touching a wall. :func:`astar` finds the shortest 8-connected path between two free cells
(octile distance as the heuristic, which is exact on an empty grid, so A* returns optimal
paths); :func:`waypoint_along` walks a distance along it; :meth:`OccupancyGrid.segment_free`
checks a straight move and :meth:`OccupancyGrid.path_free` a move along a polyline (a
controller's recorded body path).
"""

from __future__ import annotations

import heapq
import itertools
import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from rfqd_rt.maze import Maze

__all__ = ["NoPathError", "OccupancyGrid", "Path2D", "astar", "waypoint_along"]

Path2D = list[tuple[float, float]]


class NoPathError(ValueError):
    """No path between the two points; the message says which end is the problem."""


@dataclass(frozen=True)
class OccupancyGrid:
    """``blocked[i, j]`` for the cell whose centre is ``(x0 + (i + 0.5) r, y0 + (j + 0.5) r)``."""

    blocked: np.ndarray  # (nx, ny) bool
    x0: float
    y0: float
    resolution_m: float

    @classmethod
    def from_maze(cls, maze: Maze, *, resolution_m: float, inflate_m: float) -> OccupancyGrid:
        if resolution_m <= 0 or inflate_m < 0:
            raise ValueError(
                f"grid: resolution_m = {resolution_m} must be > 0, inflate_m = {inflate_m} >= 0"
            )
        nx = math.ceil((maze.x_max - maze.x_min) / resolution_m)
        ny = math.ceil((maze.y_max - maze.y_min) / resolution_m)
        xs = maze.x_min + (np.arange(nx) + 0.5) * resolution_m
        ys = maze.y_min + (np.arange(ny) + 0.5) * resolution_m
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        walls = np.zeros((nx, ny), dtype=bool)
        for w in maze.walls:
            walls |= (gx >= w.x_min) & (gx <= w.x_max) & (gy >= w.y_min) & (gy <= w.y_max)
        # Distance of each cell to the nearest wall cell or to the arena's edge (m).
        to_wall = (
            ndimage.distance_transform_edt(~walls) * resolution_m
            if walls.any()
            else np.full((nx, ny), np.inf)
        )
        to_edge = np.minimum.reduce(
            [gx - maze.x_min, maze.x_max - gx, gy - maze.y_min, maze.y_max - gy]
        )
        return cls(blocked=(to_wall <= inflate_m) | (to_edge <= inflate_m) | walls,
                   x0=maze.x_min, y0=maze.y_min, resolution_m=resolution_m)  # fmt: skip

    def cell(self, x: float, y: float) -> tuple[int, int]:
        return int((x - self.x0) // self.resolution_m), int((y - self.y0) // self.resolution_m)

    def centre(self, i: int, j: int) -> tuple[float, float]:
        return self.x0 + (i + 0.5) * self.resolution_m, self.y0 + (j + 0.5) * self.resolution_m

    def in_grid(self, i: int, j: int) -> bool:
        return 0 <= i < self.blocked.shape[0] and 0 <= j < self.blocked.shape[1]

    def free(self, x: float, y: float) -> bool:
        i, j = self.cell(x, y)
        return self.in_grid(i, j) and not bool(self.blocked[i, j])

    def nearest_free(self, x: float, y: float) -> tuple[float, float]:
        """The centre of the free cell nearest ``(x, y)``: where to plan from when the robot
        stands closer to a wall than its radius."""
        free = np.argwhere(~self.blocked)
        if len(free) == 0:
            raise NoPathError("the maze has no free cell for the robot")
        centres = np.array([self.x0, self.y0]) + (free + 0.5) * self.resolution_m
        i = int(np.argmin(np.hypot(centres[:, 0] - x, centres[:, 1] - y)))
        return float(centres[i, 0]), float(centres[i, 1])

    def segment_free(self, a: tuple[float, float], b: tuple[float, float]) -> bool:
        """True if the straight move from ``a`` to ``b`` never enters a blocked cell (sampled
        at half a cell). A start already in a blocked cell (the robot stands too close to a
        wall) may move out of it: only entering counts."""
        return self.path_free(np.array([a, b], dtype=float))

    def path_free(self, points: np.ndarray) -> bool:
        """True if the move along the polyline ``points`` never enters a blocked cell.

        Args:
            points: (k >= 2, 2) the move's points (m), its start first; each segment is
                sampled at half a cell. As :meth:`segment_free`, a start in a blocked cell
                may move out of it: only entering counts.
        """
        p = np.asarray(points, dtype=float)
        if p.ndim != 2 or p.shape[1] != 2 or len(p) < 2:
            raise ValueError(f"path_free: points of shape {p.shape}, need (k >= 2, 2)")
        xs, ys = [p[:1, 0]], [p[:1, 1]]
        for a, b in itertools.pairwise(p):
            steps = max(1, math.ceil(math.dist(a, b) / (0.5 * self.resolution_m)))
            t = np.linspace(0.0, 1.0, steps + 1)[1:]
            xs.append(a[0] + t * (b[0] - a[0]))
            ys.append(a[1] + t * (b[1] - a[1]))
        i = np.floor((np.concatenate(xs) - self.x0) / self.resolution_m).astype(int)
        j = np.floor((np.concatenate(ys) - self.y0) / self.resolution_m).astype(int)
        inside = (i >= 0) & (i < self.blocked.shape[0]) & (j >= 0) & (j < self.blocked.shape[1])
        free = inside.copy()
        free[inside] = ~self.blocked[i[inside], j[inside]]
        out = np.flatnonzero(free)  # the first free sample: the move has left a blocked start
        return len(out) > 0 and bool(free[out[0] :].all())


_MOVES = [(di, dj, math.hypot(di, dj)) for di in (-1, 0, 1) for dj in (-1, 0, 1) if di or dj]


def _octile(a: tuple[int, int], b: tuple[int, int]) -> float:
    dx, dy = abs(a[0] - b[0]), abs(a[1] - b[1])
    return max(dx, dy) + (math.sqrt(2) - 1) * min(dx, dy)


def astar(grid: OccupancyGrid, start: tuple[float, float], goal: tuple[float, float]) -> Path2D:
    """The shortest free path from ``start`` to ``goal`` as cell centres (m), ending at
    ``goal`` itself; raises :class:`NoPathError` naming why there is none."""
    s, g = grid.cell(*start), grid.cell(*goal)
    for what, c, p in (("start", s, start), ("goal", g, goal)):
        if not grid.in_grid(*c):
            raise NoPathError(f"the {what} ({p[0]:.2f}, {p[1]:.2f}) is outside the maze")
        if grid.blocked[c]:
            raise NoPathError(f"the {what} ({p[0]:.2f}, {p[1]:.2f}) is in a wall or closer to one "
                              "than the robot's radius")  # fmt: skip
    best = {s: 0.0}
    parent: dict[tuple[int, int], tuple[int, int]] = {}
    frontier = [(_octile(s, g), 0.0, s)]
    while frontier:
        _, cost, c = heapq.heappop(frontier)
        if c == g:
            cells = [c]
            while cells[-1] in parent:
                cells.append(parent[cells[-1]])
            path = [grid.centre(*cell) for cell in reversed(cells)]
            return [*path[:-1], (float(goal[0]), float(goal[1]))]
        if cost > best.get(c, math.inf):
            continue
        for di, dj, step in _MOVES:
            n = (c[0] + di, c[1] + dj)
            if not grid.in_grid(*n) or grid.blocked[n]:
                continue
            # No corner cutting: a diagonal move needs both side cells free.
            if di and dj and (grid.blocked[c[0] + di, c[1]] or grid.blocked[c[0], c[1] + dj]):
                continue
            new = cost + step
            if new < best.get(n, math.inf):
                best[n], parent[n] = new, c
                heapq.heappush(frontier, (new + _octile(n, g), new, n))
    raise NoPathError(
        f"the goal ({goal[0]:.2f}, {goal[1]:.2f}) cannot be reached from ({start[0]:.2f}, "
        f"{start[1]:.2f}): every way is narrower than the robot"
    )


def waypoint_along(path: Path2D, distance_m: float) -> tuple[float, float]:
    """The point ``distance_m`` along ``path`` from its first point (its end if shorter)."""
    if not path:
        raise ValueError("waypoint_along: empty path")
    left = distance_m
    for a, b in itertools.pairwise(path):
        step = math.dist(a, b)
        if step >= left:
            t = left / step if step > 0 else 0.0
            return a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])
        left -= step
    return path[-1]
