"""Reset-free Trial-and-Error: the repertoire corrected by what the robot does (pure).

:class:`RepertoireGP` holds one Gaussian process per output (dx, dy, cos and sin of the
turn) over the archive's descriptors, whose prior mean is each controller's recorded
outcome: with nothing observed the prediction *is* the archive; each executed action moves
the controllers near it towards what was seen. An exact GP in numpy (Cholesky,
squared-exponential kernel with the fixed hyper-parameters of ``[navigation]``), as in the
RTE paper: a few hundred observations over a few hundred descriptors.

- :func:`choose_action`: the controller whose predicted end point lands nearest the next
  waypoint without its move crossing a wall (a straight line, or the recorded body path
  brought to the end by :func:`path_to_end`), scored ``sqrt(d^2 + w (var_dx + var_dy))``
  (docs/decisions/uncertainty-weight.md); ``clear_grid`` prefers moves clear of the walls
  (docs/decisions/collision-rules.md).
- The mapped prior (:attr:`RepertoireGP.uses_mapped_prior`): a similarity fitted to the
  moves that touched no wall corrects every record at once, used once the records miss by
  :data:`MAP_MISS_FACTOR` times what the GP expects (docs/decisions/mapped-prior.md).
- :func:`censored_outcome`: an action a wall stopped teaches, along each touched wall's
  normal, only what the wall cannot explain; the measurement itself still predicts the
  controller from about the same place (docs/decisions/collision-learning.md).
"""

# Long module: the GP, the mapped prior, censoring and the move choice are one predictor.

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.linalg import cho_factor, cho_solve

from rfqd_rt.planning import OccupancyGrid
from rfqd_rt.pose import Pose2D, wrap_angle

__all__ = [
    "ActionChoice",
    "RepertoireGP",
    "censored_outcome",
    "choose_action",
    "distinct_directions",
    "outcome_vector",
    "path_to_end",
]

OUTPUTS = ("dx_m", "dy_m", "cos_turn", "sin_turn")
# The records are taken to be wrong (a damaged leg) once the GP over them has missed this
# many times the squared error its variance expects. Measured on the default maze with the
# 2-hour repertoires: an intact robot's misses reach 1.1-1.9 times it (walls bend moves
# that touch nothing, and the variance of a re-picked controller is the noise's), a damaged
# leg's 4-7 times it; and a prior mapped on an intact robot's small misses made its picks
# worse (seed 0: median 24 actions against 14), so a margin, not "more than expected".
MAP_MISS_FACTOR = 3.0


def outcome_vector(dx_m: float, dy_m: float, turn_rad: float) -> np.ndarray:
    return np.array([dx_m, dy_m, math.cos(turn_rad), math.sin(turn_rad)])


def distinct_directions(
    normals: np.ndarray, *, min_angle_rad: float = math.radians(30.0)
) -> np.ndarray:
    """The distinct directions among unit vectors ``normals``, (k, 2): each group of vectors
    within ``min_angle_rad`` of its first member is replaced by its normalised mean.

    Args:
        normals: (m, 2) unit vectors (a wall's contact points give many, nearly equal).

    Returns:
        (k, 2) unit vectors, k <= m, in the order their groups were first seen.
    """
    n = np.asarray(normals, dtype=float).reshape(-1, 2)
    cos_min = math.cos(min_angle_rad)
    groups: list[list[np.ndarray]] = []
    for v in n:
        for group in groups:
            if float(group[0] @ v) >= cos_min:
                group.append(v)
                break
        else:
            groups.append([v])
    means = [np.mean(g, axis=0) for g in groups]
    return np.array([m / np.linalg.norm(m) for m in means if np.linalg.norm(m) > 0]).reshape(-1, 2)


def censored_outcome(
    predicted: np.ndarray, observed: np.ndarray, into_walls: np.ndarray
) -> np.ndarray:
    """What an action a wall blocked says about its controller: ``observed`` with its
    displacement along each wall's normal raised to the ``predicted`` one where the wall
    can explain the shortfall.

    A wall stops the robot moving into it, never out of it or along it: along a normal
    ``n`` (from the robot into the wall) the controller would have gone at least
    ``observed . n``, so where the prediction says further (``predicted . n`` larger) the
    prediction is kept; where it says less (the robot drifted into a wall it was not
    predicted to reach) the observation is evidence and is kept. The displacement along the
    wall and the turn are the observed ones. A censored observation, after the GP's for
    bounded outcomes; why: learning blocked outcomes as they are taught RTE that every
    controller near a wall stays there (the wall trap of the README's navigation section).

    Args:
        predicted: (4,) the outcome the controller was chosen for (dx, dy, cos, sin).
        observed: (4,) what it did, in the frame of its start pose.
        into_walls: (k, 2) unit vectors from the robot into each wall it touched, in the
            same frame (:func:`distinct_directions` of the contact normals); k = 0: none.

    Returns:
        (4,) the outcome to learn.
    """
    value = np.array(observed, dtype=float)
    wanted = np.asarray(predicted, dtype=float)[:2]
    for n in np.asarray(into_walls, dtype=float).reshape(-1, 2):
        shortfall = float(wanted @ n - value[:2] @ n)
        if shortfall > 0.0:
            value[:2] += shortfall * n
    return value


class RepertoireGP:
    """One GP per output over the repertoire's descriptors (module docstring)."""

    def __init__(
        self, descriptors: np.ndarray, outcomes: np.ndarray, *, length_scale_m: float,
        signal_var_m2: float, heading_signal_var: float, noise_var: float,
        prior_map_ridge: float = 0.0,
    ) -> None:  # fmt: skip
        d, o = np.asarray(descriptors, dtype=float), np.asarray(outcomes, dtype=float)
        if d.ndim != 2 or d.shape[1] != 2 or len(d) == 0:
            raise ValueError(f"descriptors: shape {d.shape}, need (n >= 1, 2)")
        if o.shape != (len(d), len(OUTPUTS)):
            raise ValueError(f"outcomes: shape {o.shape}, need ({len(d)}, 4): dx, dy, cos, sin")
        if not (
            length_scale_m > 0 and signal_var_m2 > 0 and heading_signal_var > 0 and noise_var > 0
        ):
            raise ValueError("GP: length scale and variances must be > 0")
        if not prior_map_ridge >= 0:
            raise ValueError(f"prior_map_ridge = {prior_map_ridge!r}: must be >= 0")
        self.prior_map_ridge = prior_map_ridge
        self._fits_prior: list[bool] = []
        self._measured: list[np.ndarray] = []  # the very arrays of _values unless censored
        self._prior_mapped: np.ndarray | None = None
        self._k_star = np.zeros((len(d), 0))
        self._factors: list[tuple[np.ndarray, bool]] = []
        self.descriptors, self.prior = d, o
        self.length_scale_m = length_scale_m
        self.signal_var = np.array(
            [signal_var_m2, signal_var_m2, heading_signal_var, heading_signal_var]
        )
        self.noise_var = noise_var
        self._observed: list[int] = []
        self._values: list[np.ndarray] = []
        self._noise: list[float] = []
        self._mean_fixed = self._mean_mapped = o.copy()
        self._errors_m2 = [0.0, 0.0]  # squared errors of the fixed and the mapped prior's GP
        self._expected_m2 = 0.0  # the variance the fixed one's GP gave those errors
        self._displacement_var = np.full(len(d), 2.0 * signal_var_m2)

    def _kernel(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Unit-variance squared-exponential kernel between descriptor sets."""
        d2 = ((a[:, None, :] - b[None, :, :]) ** 2).sum(axis=-1)
        return np.exp(-0.5 * d2 / self.length_scale_m**2)

    @property
    def observations(self) -> int:
        return len(self._observed)

    def observe(
        self, index: int, outcome: np.ndarray, *, noise_var: float | None = None,
        fits_prior: bool = True, measured: np.ndarray | None = None,
    ) -> None:  # fmt: skip
        """Controller ``index`` was executed and did ``outcome`` (dx, dy, cos, sin).

        ``noise_var``: this observation's noise variance (None: the GP's ``noise_var``); a
        larger one for an outcome the controller is only partly to blame for (a wall in the
        way) moves the predictions less. ``fits_prior``: whether the map of the prior
        (``prior_map_ridge``) is fitted to it and judged by it (not an outcome a wall bent).
        ``measured``: when ``outcome`` is not what was measured (:func:`censored_outcome`),
        the measurement, which :meth:`mean` can be asked to use instead (``measured_at``).
        """
        if not 0 <= index < len(self.descriptors):
            raise IndexError(f"controller {index}: the repertoire has {len(self.descriptors)}")
        noise = self.noise_var if noise_var is None else noise_var
        if not noise > 0:
            raise ValueError(f"noise_var = {noise_var!r}: must be > 0")
        value = np.asarray(outcome, dtype=float)
        if fits_prior and self.prior_map_ridge > 0.0:
            # Judged before it is learned: each prior's squared error on this action, and the
            # variance the GP over the records expected of it.
            for which, mean in enumerate((self._mean_fixed, self._mean_mapped)):
                self._errors_m2[which] += float(((mean[index, :2] - value[:2]) ** 2).sum())
            self._expected_m2 += float(self._displacement_var[index]) + 2.0 * noise
        self._observed.append(int(index))
        self._values.append(value)
        self._noise.append(float(noise))
        self._fits_prior.append(bool(fits_prior))
        self._measured.append(value if measured is None else np.asarray(measured, dtype=float))
        # The kernel's solves do not depend on the prior: made once, used for both.
        x = self.descriptors[self._observed]
        k, k_star = self._kernel(x, x), self._kernel(self.descriptors, x)  # (m, m), (n, m)
        factors = [cho_factor(s * k + np.diag(self._noise)) for s in self.signal_var]
        # dx and dy share the kernel and the signal variance: one posterior variance,
        # s - s^2 k_*^T (s K + noise I)^-1 k_*, for each of them (whatever the prior).
        s = self.signal_var[0]
        explained = s * s * np.einsum("nm,mn->n", k_star, cho_solve(factors[0], k_star.T))
        self._displacement_var = 2.0 * np.maximum(s - explained, 0.0)
        self._k_star, self._factors = k_star, factors
        self._mean_fixed = self._posterior(self.prior, self._values)
        self._prior_mapped = self._mapped_prior()
        self._mean_mapped = (
            self._mean_fixed
            if self._prior_mapped is None
            else self._posterior(self._prior_mapped, self._values)
        )

    @property
    def uses_mapped_prior(self) -> bool:
        """Whether :meth:`mean` is the GP over the mapped prior: the GP over the records has
        missed the actions the map is fitted on (each judged before it was learned) by
        :data:`MAP_MISS_FACTOR` times the squared error its own variance allows, and the
        mapped prior has missed them by less."""
        fixed, mapped = self._errors_m2
        return fixed > MAP_MISS_FACTOR * self._expected_m2 and mapped < fixed

    def _mapped_prior(self) -> np.ndarray | None:
        """The prior with its displacements mapped (None: the map is off or unfitted), (n, 4).

        The map turns and scales every recorded displacement and adds a drift (a similarity,
        ``z' = a z + b`` in complex numbers), a ridge regression of the observed displacements
        on the recorded ones pulled towards the identity with weight ``prior_map_ridge``
        (m^2; each observation weighs its squared displacement, about 0.06 m^2 for a 25 cm
        move): a damaged leg that shortens or turns every move is seen in a few actions by
        every controller, not only by those near the ones executed (a learned transform of
        the prior mean, as limbo's ``FunctionARD``). On an intact robot the map was
        measured to hurt (fitted to small misses, it moved every prediction), hence the gate
        (:attr:`uses_mapped_prior`).
        """
        if self.prior_map_ridge == 0.0 or not any(self._fits_prior):
            return None
        rows = [i for i, fits in zip(self._observed, self._fits_prior, strict=True) if fits]
        seen = np.stack([v for v, fits in zip(self._values, self._fits_prior, strict=True) if fits])
        # A similarity, z' = a z + b in complex numbers (a turns and scales every move, b adds
        # a drift), not a full affine map: fitted to a few moves that all went the same way
        # (a leg dragging the robot along a wall), an affine map turned every record into
        # that one move, and no controller was predicted to go anywhere else (a trial stuck
        # for 95 actions). The offset's feature is a typical record's length, not 1, so that
        # one ridge holds the offset as firmly as the scale.
        unit_m = float(np.sqrt(np.mean(self.prior[:, :2] ** 2))) or 1.0
        x, y = self.prior[rows, 0], self.prior[rows, 1]
        ones, zeros = np.full(len(rows), unit_m), np.zeros(len(rows))
        # Unknowns (re a, im a, re b, im b); rows: the x then the y of every fitted move.
        design = np.vstack([np.column_stack([x, -y, ones, zeros]),
                            np.column_stack([y, x, zeros, ones])])  # fmt: skip
        target = np.concatenate([seen[:, 0], seen[:, 1]])
        ridge = self.prior_map_ridge * np.eye(4)
        identity = np.array([1.0, 0.0, 0.0, 0.0])
        a_re, a_im, b_re, b_im = np.linalg.solve(
            design.T @ design + ridge, design.T @ target + ridge @ identity
        )
        prior = self.prior.copy()
        px, py = self.prior[:, 0], self.prior[:, 1]
        prior[:, 0] = a_re * px - a_im * py + b_re * unit_m
        prior[:, 1] = a_im * px + a_re * py + b_im * unit_m
        return prior

    def _posterior(self, prior: np.ndarray, values: list[np.ndarray]) -> np.ndarray:
        """The posterior mean over ``prior`` given ``values`` at the observed controllers,
        (n, 4): per output, ``prior + s K_* (s K + noise I)^-1 r`` with that output's signal
        variance ``s`` (the kernel's factors are the last observation's)."""
        residual = np.stack(values) - prior[self._observed]  # (m, 4)
        mean = prior.copy()
        for out, (s, factor) in enumerate(zip(self.signal_var, self._factors, strict=True)):
            mean[:, out] += s * self._k_star @ cho_solve(factor, residual[:, out])
        return mean

    def _with_measured(self, prior: np.ndarray, measured_at: Sequence[int]) -> np.ndarray:
        values = list(self._values)
        for k in measured_at:
            values[k] = self._measured[k]
        return self._posterior(prior, values)

    def mean_over_records(self, measured_at: Sequence[int] = ()) -> np.ndarray:
        """The posterior mean over the recorded outcomes (the fixed prior), (n, 4), whichever
        prior :meth:`mean` uses; ``measured_at`` as :meth:`mean`'s."""
        if not any(self._values[k] is not self._measured[k] for k in measured_at):
            return self._mean_fixed.copy()
        return self._with_measured(self.prior, measured_at)

    def mean(self, measured_at: Sequence[int] = ()) -> np.ndarray:
        """Posterior mean outcome of every controller, (n, 4): over the mapped prior
        when :attr:`uses_mapped_prior`, else over the records.

        Args:
            measured_at: observations (0-based, in the order observed) whose measured
                outcome is used instead of the one learned (``observe``'s ``measured``):
                the blocked actions that started where the robot is now, whose wall is
                still in the way.
        """
        mapped = self.uses_mapped_prior and self._prior_mapped is not None
        if not any(self._values[k] is not self._measured[k] for k in measured_at):
            return (self._mean_mapped if mapped else self._mean_fixed).copy()
        return self._with_measured(self._prior_mapped if mapped else self.prior, measured_at)

    def displacement_var_m2(self) -> np.ndarray:
        """Posterior variance of every controller's end point, var_dx + var_dy: (n,) (m^2).

        ``2 x gp_signal_var_m2`` for a controller far from every observation, down to about
        twice the noise variance for one just observed.
        """
        return self._displacement_var.copy()


def path_to_end(path_m: np.ndarray, end_m: np.ndarray) -> np.ndarray:
    """A recorded body path brought to another end point: each point shifted by the end's
    correction times the share of the path's points up to it (time-linear), (k, 2).

    Why a shift and not a turn and scale (a similarity) about the start: it is defined for a
    controller that ends near where it started, and on the 2-hour seed-1 repertoire's maze
    actions (64 controllers executed twice or more), another execution's path brought to
    this one's end either way lies within a median 4.7 cm of it (90th percentile 9.4 cm
    shifted, 9.8 cm turned), against 7.4 cm (15.0 cm) for the straight line.

    Args:
        path_m: (k, 2) points of the body's path in the frame of its start pose, equally
            spaced in time, the start itself left out and the end last (m).
        end_m: (2,) where the path should end instead, in the same frame (m).
    """
    path = np.asarray(path_m, dtype=float)
    share = np.arange(1, len(path) + 1)[:, None] / len(path)
    return path + share * (np.asarray(end_m, dtype=float) - path[-1])


@dataclass(frozen=True, slots=True)
class ActionChoice:
    index: int  # the controller
    predicted_end: Pose2D  # world frame
    distance_to_waypoint_m: float  # of the predicted (mean) end point
    free_candidates: int  # controllers whose move (straight, or its path) keeps clear of walls
    end_std_m: float = 0.0  # the GP's standard deviation of that end point (sqrt(var_dx + var_dy))


def choose_action(
    pose: Pose2D,
    predicted: np.ndarray,
    waypoint: tuple[float, float],
    grid: OccupancyGrid,
    *,
    displacement_var_m2: np.ndarray | None = None,
    uncertainty_weight: float = 0.0,
    clear_grid: OccupancyGrid | None = None,
    allowed: np.ndarray | None = None,
    paths_m: np.ndarray | None = None,
) -> ActionChoice | None:
    """The controller expected to land nearest ``waypoint`` without crossing a wall.

    Args:
        pose: the robot's pose (world frame).
        predicted: (n, 4) outcomes (dx, dy, cos, sin) in the robot's frame.
        waypoint: (x, y) to aim at (m).
        grid: the straight move from ``pose`` to the predicted end must stay on free cells.
        displacement_var_m2: (n,) var_dx + var_dy of each end point (the GP's); None: zero.
        uncertainty_weight: ``w`` of the score ``sqrt(d^2 + w var)`` (module docstring).
        clear_grid: if given, the best-scoring free move that also stays on free cells of
            this (more inflated) grid is taken, and only if there is none the best free move
            (module docstring).
        allowed: (n,) bool, the controllers that may be chosen (None: all).
        paths_m: (n, k, 2) each controller's body path in the frame of its start pose
            (:func:`path_to_end`'s ``path_m``), NaN rows for one whose path is unknown; the
            move checked against the walls is that path brought to the predicted end, not
            the straight line (None, or a NaN row: the straight line).

    Returns:
        The choice, or None if every allowed move would cross a blocked cell.
    """
    if uncertainty_weight < 0.0:
        raise ValueError(f"uncertainty_weight = {uncertainty_weight!r}: must be >= 0")
    c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
    dx, dy = predicted[:, 0], predicted[:, 1]
    ex, ey = pose.x_m + c * dx - s * dy, pose.y_m + s * dx + c * dy
    distance = np.hypot(ex - waypoint[0], ey - waypoint[1])
    var = np.zeros(len(predicted)) if displacement_var_m2 is None else displacement_var_m2
    if var.shape != distance.shape:
        raise ValueError(f"displacement_var_m2: shape {var.shape}, need {distance.shape}")
    score = np.sqrt(distance**2 + uncertainty_weight * var)
    here = (pose.x_m, pose.y_m)
    free = 0
    best = None
    best_clear = None
    if allowed is not None and np.shape(allowed) != distance.shape:
        raise ValueError(f"allowed: shape {np.shape(allowed)}, need {distance.shape}")
    if paths_m is not None and (paths_m.ndim != 3 or paths_m.shape[::2] != (len(predicted), 2)):
        raise ValueError(f"paths_m: shape {paths_m.shape}, need ({len(predicted)}, k, 2)")
    rotation = np.array([[c, -s], [s, c]])
    for i in np.argsort(score, kind="stable"):
        if allowed is not None and not allowed[i]:
            continue
        if paths_m is None or np.isnan(paths_m[i]).any():
            move = np.array([here, (ex[i], ey[i])])
        else:
            local = path_to_end(paths_m[i], predicted[i, :2])
            move = np.vstack([here, np.asarray(here) + local @ rotation.T])
        if not grid.path_free(move):
            continue
        free += 1
        if best is None:
            best = int(i)
        if best_clear is None and clear_grid is not None and clear_grid.path_free(move):
            best_clear = int(i)
    if best is None:
        return None
    if best_clear is not None:
        best = best_clear
    turn = math.atan2(predicted[best, 3], predicted[best, 2])
    end = Pose2D(float(ex[best]), float(ey[best]), float(wrap_angle(pose.yaw_rad + turn)))
    return ActionChoice(best, end, float(distance[best]), free, float(math.sqrt(var[best])))
