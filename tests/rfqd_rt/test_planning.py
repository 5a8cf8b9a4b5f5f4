"""rfqd_rt.maze and rfqd_rt.planning: maze files, the inflated grid, A*, waypoints."""

from __future__ import annotations

import itertools
import math
import re

import numpy as np
import pytest

from rfqd_rt.maze import (
    WALL_HEIGHT_M,
    Box,
    Maze,
    MazeError,
    default_maze_path,
    load_maze,
    parse_maze,
)
from rfqd_rt.planning import NoPathError, OccupancyGrid, astar, waypoint_along
from rfqd_rt.pose import Pose2D


def maze(walls: tuple[Box, ...] = (), size: float = 1.0) -> Maze:
    return Maze(name="t", x_min=0.0, x_max=size, y_min=0.0, y_max=size, start=Pose2D(0.1, 0.1, 0.0),
                goal=(0.9, 0.9), walls=walls)  # fmt: skip


def grid_of(m: Maze, inflate: float = 0.0) -> OccupancyGrid:
    return OccupancyGrid.from_maze(m, resolution_m=0.05, inflate_m=inflate)


def length(path: list[tuple[float, float]]) -> float:
    return sum(math.dist(a, b) for a, b in itertools.pairwise(path))


def test_on_an_empty_grid_a_star_goes_straight() -> None:
    path = astar(grid_of(maze()), (0.125, 0.125), (0.875, 0.875))
    assert path[0] == pytest.approx((0.125, 0.125))
    assert path[-1] == (0.875, 0.875)
    assert length(path) == pytest.approx(math.dist((0.125, 0.125), (0.875, 0.875)), rel=1e-6)


def test_a_star_goes_round_a_wall_through_the_gap() -> None:
    wall = Box(0.45, 0.0, 0.55, 0.7)  # a gap above y = 0.7
    path = astar(grid_of(maze((wall,))), (0.2, 0.2), (0.8, 0.2))
    assert max(y for _, y in path) > 0.7
    assert all(not wall.contains(x, y) for x, y in path)


def test_inflation_closes_a_gap_narrower_than_the_robot() -> None:
    walls = (Box(0.45, 0.0, 0.55, 0.45), Box(0.45, 0.55, 0.55, 1.0))  # a 10 cm slot
    assert astar(grid_of(maze(walls), inflate=0.0), (0.2, 0.5), (0.8, 0.5))
    with pytest.raises(NoPathError, match=r"cannot be reached from \(0\.20, 0\.50\)"):
        astar(grid_of(maze(walls), inflate=0.1), (0.2, 0.5), (0.8, 0.5))


def test_a_narrow_corridor_just_wide_enough_is_found() -> None:
    walls = (Box(0.3, 0.0, 0.7, 0.4), Box(0.3, 0.6, 0.7, 1.0))  # 20 cm corridor
    path = astar(grid_of(maze(walls), inflate=0.05), (0.1, 0.5), (0.9, 0.5))
    assert all(0.4 < y < 0.6 for x, y in path if 0.3 < x < 0.7)


def test_blocked_ends_are_named() -> None:
    wall = Box(0.0, 0.0, 0.3, 0.3)
    grid = grid_of(maze((wall,)))
    with pytest.raises(NoPathError, match=r"the start \(0\.10, 0\.10\) is in a wall"):
        astar(grid, (0.1, 0.1), (0.9, 0.9))
    with pytest.raises(NoPathError, match=r"the goal .* is outside the maze"):
        astar(grid, (0.9, 0.9), (1.5, 0.5))


def test_an_enclosed_goal_is_unreachable_with_a_clear_message() -> None:
    box = (Box(0.6, 0.6, 1.0, 0.65), Box(0.6, 0.6, 0.65, 1.0))  # the goal's corner walled off
    with pytest.raises(NoPathError, match="cannot be reached"):
        astar(grid_of(maze(box)), (0.1, 0.1), (0.9, 0.9))


def test_waypoints_walk_along_the_path() -> None:
    path = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)]
    assert waypoint_along(path, 0.5) == pytest.approx((0.5, 0.0))
    assert waypoint_along(path, 1.5) == pytest.approx((1.0, 0.5))
    assert waypoint_along(path, 9.0) == (1.0, 1.0)


def test_segments_may_leave_a_blocked_start_but_never_enter_a_wall() -> None:
    grid = grid_of(maze((Box(0.45, 0.0, 0.55, 1.0),)), inflate=0.05)
    assert grid.segment_free((0.1, 0.5), (0.3, 0.5))
    assert not grid.segment_free((0.1, 0.5), (0.9, 0.5))  # through the wall
    assert grid.segment_free((0.38, 0.5), (0.1, 0.5))  # from too close, away from it
    assert not grid.segment_free((0.38, 0.5), (0.42, 0.5))  # from too close, into it


def test_a_path_is_checked_along_every_segment_not_its_chord() -> None:
    # A wall from y = 0.4 to 0.6 at x = 0.45-0.55: the chord from (0.1, 0.5) to (0.9, 0.5)
    # crosses it, a path round its end does not; a path that bulges into it does.
    grid = grid_of(maze((Box(0.45, 0.4, 0.55, 0.6),)))
    around = np.array([[0.1, 0.5], [0.3, 0.8], [0.7, 0.8], [0.9, 0.5]])
    assert not grid.segment_free((0.1, 0.5), (0.9, 0.5))
    assert grid.path_free(around)
    bulge = np.array([[0.1, 0.2], [0.5, 0.5], [0.9, 0.2]])
    assert grid.segment_free((0.1, 0.2), (0.9, 0.2))
    assert not grid.path_free(bulge)
    # The start rule is the segment's: out of a blocked start, never back in.
    assert grid.path_free(np.array([[0.44, 0.5], [0.3, 0.5], [0.2, 0.3]]))
    assert not grid.path_free(np.array([[0.44, 0.5], [0.3, 0.5], [0.5, 0.5]]))
    assert not grid.path_free(np.array([[0.1, 0.5], [1.5, 0.5]]))  # out of the arena
    with pytest.raises(ValueError, match="need \\(k >= 2, 2\\)"):
        grid.path_free(np.array([[0.1, 0.5]]))


def test_the_default_maze_is_solvable_for_the_qutee() -> None:
    m = load_maze()
    assert math.dist((m.start.x_m, m.start.y_m), m.goal) == pytest.approx(1.5)
    grid = OccupancyGrid.from_maze(m, resolution_m=0.02, inflate_m=0.18)
    path = astar(grid, (m.start.x_m, m.start.y_m), m.goal)
    assert length(path) > 2.0  # it has to go round both walls


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[arena]\\nx_min=0\\n", "needs 'x_max'"),
        ('[arena]\\nx_min=0\\nx_max=1\\ny_min=0\\ny_max="a"\\n', "arena.y_max = 'a'"),
        ("[arena]\\nx_min=1\\nx_max=0\\ny_min=0\\ny_max=1\\n[start]\\nx=0\\ny=0\\n[goal]\\nx=0\\ny=0\\n",
         "x_min < x_max"),
        ("[arena]\\nx_min=0\\nx_max=1\\ny_min=0\\ny_max=1\\n[start]\\nx=0.5\\ny=0.5\\n[goal]\\nx=0.9\\ny=0.9\\n"
         "[[walls]]\\nbox=[0.4,0.4,0.6,0.6]\\n", "the start (0.5, 0.5) is in a wall"),
        ("[arena]\\nx_min=0\\nx_max=1\\ny_min=0\\ny_max=1\\n[start]\\nx=0.1\\ny=0.1\\n[goal]\\nx=0.9\\ny=0.9\\n"
         "[[walls]]\\nbox=[0.4,0.4]\\n", "walls[0].box"),
        ("colour = 1\\n", "unknown keys ['colour']"),
        ("[arena]\\nx_min=0\\nx_max=1\\ny_min=0\\ny_max=1\\nwall_height=0\\n[start]\\nx=0.1\\ny=0.1\\n"
         "[goal]\\nx=0.9\\ny=0.9\\n", "arena.wall_height = 0.0: must be > 0 (m)"),
        ('[arena]\\nx_min=0\\nx_max=1\\ny_min=0\\ny_max=1\\nwall_height="tall"\\n[start]\\nx=0.1\\n'
         "y=0.1\\n[goal]\\nx=0.9\\ny=0.9\\n", "arena.wall_height = 'tall': must be a finite"),
    ],
)  # fmt: skip
def test_bad_maze_files_say_what_is_wrong(text: str, message: str) -> None:
    with pytest.raises(MazeError, match=re.escape(message)):
        parse_maze(text.replace("\\n", "\n"))


def test_walls_are_too_high_for_the_qutee_to_climb_unless_a_file_says() -> None:
    from drivers.qutee_urdf import QuteeGeometry

    # The robot climbs walls of its own standing height (rfqd_rt.maze's docstring).
    body_m = QuteeGeometry().standing_height_m
    for path in sorted(default_maze_path().parent.glob("*.toml")):
        assert load_maze(path).wall_height_m >= 2 * body_m - 0.01, path.name
    bare = (
        "[arena]\nx_min=0\nx_max=1\ny_min=0\ny_max=1\n[start]\nx=0.1\ny=0.1\n[goal]\nx=0.9\ny=0.9\n"
    )
    assert parse_maze(bare).wall_height_m == WALL_HEIGHT_M
    low = parse_maze(bare.replace("y_max=1\n", "y_max=1\nwall_height=0.05\n"))
    assert low.wall_height_m == 0.05


@pytest.mark.parametrize(("name", "detour_m"), [("u-turn.toml", 3.2), ("zigzag.toml", 3.6)])
def test_the_other_shipped_mazes_are_solvable_for_the_qutee(name: str, detour_m: float) -> None:
    m = load_maze(default_maze_path().with_name(name))
    grid = OccupancyGrid.from_maze(m, resolution_m=0.02, inflate_m=0.18)
    path = astar(grid, (m.start.x_m, m.start.y_m), m.goal)
    assert length(path) > detour_m  # round the walls, not through them
    assert not grid.segment_free((m.start.x_m, m.start.y_m), m.goal)  # no straight line
