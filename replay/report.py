"""``rfqd-rt report``: PNG figures and a text summary of a run, or several runs overlaid.

Per run, into ``<run>/report/``:

- ``archive.png``: the final archive in descriptor space, coloured by fitness, with the
  exploration and recovery radii (the paper's archive figure);
- ``trace.png``: the robot's path over the whole run with both zones, exploring and
  recovering stretches in different colours, safety events marked (the training trace);
- ``progress.png``: coverage, QD score and max fitness against real evaluations and
  against run time;
- ``model.png``: the model's training and holdout NLL per retraining, and the BSP's
  predicted disagreement, expected error (the disagreement times the calibration's factor,
  :mod:`rfqd_rt.calibration`) and actual prediction error per execution, over run time;
- ``rate.png``: evaluations per hour over the run, and cumulative evaluations;
- ``safety.png``: distance from the centre over time with the radii and every safety
  event on the timeline;
- ``summary.txt``: the numbers in a few lines.

``--compare`` overlays several runs' coverage, QD score and max fitness against
evaluations and time into one ``compare.png`` (the paper's variant plots).

Figures are drawn on :class:`matplotlib.figure.Figure` objects with the Agg canvas: no
pyplot state, no display needed.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from replay.run_data import RunData, Trace
from rfqd_rt.recovery import passed_over

__all__ = ["REPORT_FILES", "summary_text", "write_comparison", "write_report"]

REPORT_FILES = (
    "archive.png", "trace.png", "progress.png", "model.png", "rate.png", "safety.png",
    "summary.txt",
)  # fmt: skip

_MODE_COLOURS = {"standing": "0.7", "explore": "tab:blue", "recover": "tab:orange"}
_EVENT_COLOURS = {
    "zone_exit": "tab:olive", "preemption": "tab:purple", "stop": "tab:red",
    "fault": "black", "resume": "tab:green",
}  # fmt: skip
_DPI = 110


def _figure(width: float, height: float) -> Figure:
    figure = Figure(figsize=(width, height), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def _save(figure: Figure, path: Path) -> Path:
    figure.savefig(path)
    return path


def _zones(ax: Axes, run: RunData, centre: tuple[float, float] = (0.0, 0.0)) -> None:
    z = run.config.zones
    for radius, style, label in (
        (z.exploration_radius_m, "-", f"exploration zone ({z.exploration_radius_m:g} m)"),
        (z.recovery_radius_m, "--", f"recovery zone ({z.recovery_radius_m:g} m)"),
    ):
        ax.add_patch(
            Circle(centre, radius, fill=False, linestyle=style, color="tab:red", label=label)
        )


def _empty(ax: Axes, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, wrap=True)
    ax.set_xticks([])
    ax.set_yticks([])


def _minutes(seconds: np.ndarray) -> np.ndarray:
    return np.asarray(seconds, dtype=float) / 60.0


# -- per-run figures --------------------------------------------------------------------------


def _archive_figure(run: RunData, path: Path) -> Path:
    figure = _figure(6.4, 5.6)
    ax = figure.add_subplot()
    archive = run.archive
    limit = 1.05 * max(run.config.archive.coverage_range_m, run.config.zones.recovery_radius_m)
    if archive is None or len(archive) == 0:
        _empty(ax, f"no archive to draw\n{run.archive_problem or 'the archive is empty'}")
    else:
        d, f = archive.descriptors, archive.fitnesses
        points = ax.scatter(d[:, 0], d[:, 1], c=f, cmap="viridis", s=18, edgecolors="none")
        figure.colorbar(points, ax=ax, label="fitness (arc fitness, 0 is best)")
        _zones(ax, run)
        ax.set_xlim(-limit, limit)
        ax.set_ylim(-limit, limit)
        ax.set_aspect("equal")
        ax.set_xlabel("descriptor x: final position, start frame (m)")
        ax.set_ylabel("descriptor y (m)")
        ax.legend(loc="lower left", fontsize="small")
        ax.grid(alpha=0.3)
    ax.set_title(f"archive: {len(archive) if archive is not None else 0} elites - {run.label}")
    return _save(figure, path)


def _trace_figure(run: RunData, path: Path) -> Path:
    figure = _figure(8.4, 6.0)
    ax = figure.add_subplot()
    trace = run.trace
    if len(trace.run_time_s) == 0:
        _empty(ax, "no /state messages recorded")
    else:
        for index, name in enumerate(Trace.MODES):
            chosen = trace.mode == index
            ax.scatter(trace.xy_m[chosen, 0], trace.xy_m[chosen, 1], s=2, color=_MODE_COLOURS[name],
                       label=f"{name} ({chosen.mean():.0%} of the time)")  # fmt: skip
        ax.plot(*trace.xy_m[0], marker="o", color="black", linestyle="none", label="start")
        ax.plot(*trace.xy_m[-1], marker="X", color="black", linestyle="none", label="end")
        stops = [e for e in run.safety if e.event in ("stop", "fault")]
        if stops:
            index = np.searchsorted(trace.run_time_s, [e.run_time_s for e in stops])
            at = trace.xy_m[np.clip(index, 0, len(trace.xy_m) - 1)]
            ax.plot(at[:, 0], at[:, 1], marker="*", markersize=12, color="tab:red",
                    linestyle="none", label="safety stop")  # fmt: skip
        _zones(ax, run)
        reach = max(run.config.zones.recovery_radius_m * 1.15, np.abs(trace.xy_m).max() * 1.05)
        ax.set_xlim(-reach, reach)
        ax.set_ylim(-reach, reach)
        ax.set_aspect("equal")
        ax.set_xlabel("x, run frame (m)")
        ax.set_ylabel("y (m)")
        legend = ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize="small")
        for handle in legend.legend_handles[: len(Trace.MODES)]:
            handle.set_sizes([30])  # type: ignore[union-attr]
        ax.grid(alpha=0.3)
    ax.set_title(f"robot trace over {run.segments} segment(s) - {run.label}")
    return _save(figure, path)


def _progress_figure(run: RunData, path: Path) -> Path:
    figure = _figure(12.0, 6.4)
    axes = figure.subplots(2, 3)
    m = run.metrics
    columns = (("coverage", "coverage", 100.0, "%"), ("qd_score", "QD score", 1.0, ""),
               ("max_fitness", "max fitness", 1.0, ""))  # fmt: skip
    for col, (name, title, scale, unit) in enumerate(columns):
        for row, (x, xlabel) in enumerate(
            ((m["evaluations"], "real evaluations"), (_minutes(m["run_time_s"]), "run time (min)"))
        ):
            ax = axes[row, col]
            if len(x) == 0:
                _empty(ax, "no executions in metrics.csv")
                continue
            ax.plot(x, m[name] * scale, color="tab:blue")
            ax.set_xlabel(xlabel)
            ax.set_ylabel(f"{title} ({unit})" if unit else title)
            ax.grid(alpha=0.3)
    figure.suptitle(f"archive progress - {run.label}")
    return _save(figure, path)


def _model_figure(run: RunData, path: Path) -> Path:
    figure = _figure(10.0, 6.4)
    top, bottom = figure.subplots(2, 1, sharex=True)
    if run.model:
        t = _minutes(np.array([t for t, _ in run.model]))
        top.plot(t, [m.train_nll for _, m in run.model], "o-", label="training NLL")
        top.plot(t, [m.holdout_nll for _, m in run.model], "s-", label="holdout NLL")
        top.set_ylabel("negative log-likelihood")
        top.legend(fontsize="small")
        top.grid(alpha=0.3)
    else:
        _empty(top, "no retraining recorded (variant without model, or too short a run)")
    top.set_title(f"model - {run.label}")
    predicted = [(t, e) for t, e in zip(run.episode_run_time_s, run.episodes, strict=True)
                 if e.predicted_descriptor_m is not None]  # fmt: skip
    if predicted:
        t = _minutes(np.array([t for t, _ in predicted]))
        error = [float(np.hypot(e.descriptor_m[0] - e.predicted_descriptor_m[0],  # type: ignore[index]
                                e.descriptor_m[1] - e.predicted_descriptor_m[1]))  # type: ignore[index]
                 for _, e in predicted]  # fmt: skip
        bottom.plot(
            t, error, ".", color="tab:red", label="prediction error of the executed controller (m)"
        )
        with_d = [(tt, e.disagreement_m) for tt, (_, e) in zip(t, predicted, strict=True)
                  if e.disagreement_m is not None]  # fmt: skip
        if with_d:
            bottom.plot(*zip(*with_d, strict=True), ".", color="tab:green",
                        label="predicted disagreement (m)")  # fmt: skip
        expected = [(tt, e.disagreement_m * e.disagreement_scale)
                    for tt, (_, e) in zip(t, predicted, strict=True)
                    if e.disagreement_m is not None
                    and e.disagreement_scale is not None]  # fmt: skip
        if expected:
            bottom.plot(*zip(*expected, strict=True), ".", color="tab:blue", markersize=3,
                        label="expected error: disagreement x calibration (m)")  # fmt: skip
        bottom.set_ylabel("m")
        bottom.legend(fontsize="small")
        bottom.grid(alpha=0.3)
    else:
        _empty(bottom, "no execution carried a prediction")
    bottom.set_xlabel("run time (min)")
    return _save(figure, path)


def _rate_figure(run: RunData, path: Path) -> Path:
    figure = _figure(10.0, 4.8)
    left, right = figure.subplots(1, 2)
    t = run.metrics["run_time_s"]
    t = t[np.isfinite(t)]
    if len(t) == 0:
        _empty(left, "no executions")
        _empty(right, "no executions")
    else:
        end = max(float(t.max()), 1.0)
        bins = np.linspace(0.0, end, min(20, max(2, len(t) // 5)) + 1)
        counts, edges = np.histogram(t, bins=bins)
        per_hour = counts / (np.diff(edges) / 3600.0)
        left.stairs(per_hour, _minutes(edges), fill=True, alpha=0.6)
        left.axhline(len(t) / (end / 3600.0), color="black", linestyle="--",
                     label=f"overall {len(t) / (end / 3600.0):.0f}/h")  # fmt: skip
        left.set_xlabel("run time (min)")
        left.set_ylabel("executions per hour")
        left.legend(fontsize="small")
        right.plot(_minutes(np.sort(t)), np.arange(1, len(t) + 1))
        right.set_xlabel("run time (min)")
        right.set_ylabel("executions (cumulative)")
        for ax in (left, right):
            ax.grid(alpha=0.3)
    figure.suptitle(f"evaluation rate - {run.label}")
    return _save(figure, path)


def _safety_figure(run: RunData, path: Path) -> Path:
    figure = _figure(10.0, 4.8)
    ax = figure.add_subplot()
    trace = run.trace
    if len(trace.run_time_s):
        ax.plot(_minutes(trace.run_time_s), trace.distance_m, color="0.4", linewidth=0.8,
                label="distance from centre")  # fmt: skip
    z = run.config.zones
    ax.axhline(z.exploration_radius_m, color="tab:red", label="exploration radius")
    ax.axhline(z.recovery_radius_m, color="tab:red", linestyle="--", label="recovery radius")
    # Zone exits are frequent (every outward crossing of the ring): markers on the ring;
    # the events that act (preemption, stop, fault, resume) are lines across the plot.
    exits = [e.run_time_s / 60.0 for e in run.safety if e.event == "zone_exit"]
    if exits:
        ring = [z.exploration_radius_m] * len(exits)
        ax.plot(exits, ring, "v", color=_EVENT_COLOURS["zone_exit"], markersize=5,
                label=f"zone_exit ({len(exits)})")  # fmt: skip
    for kind in ("preemption", "stop", "fault", "resume"):
        times = [e.run_time_s / 60.0 for e in run.safety if e.event == kind]
        for i, t in enumerate(times):
            ax.axvline(t, color=_EVENT_COLOURS[kind],
                       linestyle=":" if kind == "preemption" else "-",
                       linewidth=2.0 if kind in ("stop", "fault") else 1.2,
                       label=f"{kind} ({len(times)})" if i == 0 else None)  # fmt: skip
    ax.set_xlabel("run time (min)")
    ax.set_ylabel("distance from centre (m)")
    ax.set_title(f"safety: {len(run.safety)} events - {run.label}")
    ax.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.grid(alpha=0.3)
    return _save(figure, path)


def safety_rates(run: RunData) -> dict[str, float]:
    """Falls, recovery-zone exits and tip preemptions, and each per hour of run time."""
    m = run.metrics
    times = m["run_time_s"] if len(m["evaluations"]) else np.array([])
    hours = float(np.nanmax(times)) / 3600.0 if np.isfinite(times).any() else 0.0

    def count(event: str, cause: str) -> int:
        return sum(e.event == event and e.cause.startswith(cause) for e in run.safety)

    counts = {
        "falls": count("stop", "fall"),
        "zone exits": count("stop", "left the recovery zone"),
        "tip preemptions": count("preemption", "tipping"),
    }
    rates: dict[str, float] = {"hours": hours, **{k: float(v) for k, v in counts.items()}}
    for key, value in counts.items():
        rates[f"{key} per hour"] = value / hours if hours > 0 else float("nan")
    return rates


def safety_rates_text(run: RunData) -> str:
    r = safety_rates(run)
    return (f"per robot-hour ({r['hours']:.2f} h): falls {r['falls per hour']:.2f}, "
            f"recovery-zone exits {r['zone exits per hour']:.2f}, tip preemptions "
            f"{r['tip preemptions per hour']:.2f} ({r['falls']:.0f}, {r['zone exits']:.0f}, "
            f"{r['tip preemptions']:.0f} in all)")  # fmt: skip


def summary_text(run: RunData) -> str:
    """The run in a few lines of text."""
    m = run.metrics
    n = len(m["evaluations"])
    lines = [f"run {run.run_id}: variant {run.config.run.variant}, seed {run.config.run.seed}, "
             f"{run.segments} segment(s)"]  # fmt: skip
    if n == 0:
        lines.append("no executions recorded")
    else:
        end = float(np.nanmax(m["run_time_s"])) if np.isfinite(m["run_time_s"]).any() else 0.0
        judged = int(np.nanmax(m["evaluations"]))
        preempted = sum(1 for o in run.outcomes if o == "preempted")
        recoveries = sum(1 for mode in run.modes if mode == "recover")
        # Recovery's tip check (recovery.avoid_tipping): the recoveries that passed over
        # elites the model predicted would tip the robot, as their reasons say.
        avoided = [n for n in (passed_over(e.reason) for e in run.episodes) if n]
        if avoided:
            recoveries_text = (
                f"{recoveries} recoveries ({len(avoided)} passing over {sum(avoided)} elites "
                "predicted to tip)"
            )
        else:
            recoveries_text = f"{recoveries} recoveries"
        lines += [
            f"executions: {n} ({judged} judged by the archive, {preempted} preempted), "
            f"{recoveries_text}, over {end / 60:.1f} min of run time "
            f"({n / max(end, 1e-9) * 3600:.0f} per hour)",
            f"final archive: {int(m['archive_size'][-1])} elites, coverage "
            f"{m['coverage'][-1]:.1%}, QD score {m['qd_score'][-1]:.1f}, max fitness "
            f"{m['max_fitness'][-1]:.3f}",
        ]
    if run.model:
        last = run.model[-1][1]
        lines.append(
            f"model: {len(run.model)} retrainings, last v{last.version} on "
            f"{last.transitions} transitions, holdout NLL {last.holdout_nll:.2f}"
        )
    kinds: dict[str, int] = {}
    for event in run.safety:
        # A zone_exit is the exploration zone's (recovery follows), never a stop: named so
        # beside the per-hour line's recovery-zone exits (a stop's cause).
        kind = f"{event.event} ({event.cause})" if event.event == "zone_exit" else event.event
        kinds[kind] = kinds.get(kind, 0) + 1
    lines.append("safety events: " + (", ".join(f"{k} {v}" for k, v in sorted(kinds.items()))
                                      or "none"))  # fmt: skip
    lines.append(safety_rates_text(run))
    if run.archive is None:
        lines.append(f"archive figure: not drawn ({run.archive_problem})")
    for problem in run.incomplete_segments:
        lines.append(f"recording {problem} (its complete chunks are used)")
    return "\n".join(lines) + "\n"


def write_report(run: RunData, out_dir: Path | None = None) -> list[Path]:
    """Every figure of :data:`REPORT_FILES` and the summary into ``out_dir`` (default:
    the run's ``report/``); returns the paths written."""
    out = Path(out_dir) if out_dir is not None else run.directory.report_path
    out.mkdir(parents=True, exist_ok=True)
    written = [
        _archive_figure(run, out / "archive.png"),
        _trace_figure(run, out / "trace.png"),
        _progress_figure(run, out / "progress.png"),
        _model_figure(run, out / "model.png"),
        _rate_figure(run, out / "rate.png"),
        _safety_figure(run, out / "safety.png"),
    ]
    summary = out / "summary.txt"
    summary.write_text(summary_text(run), encoding="utf-8")
    return [*written, summary]


# -- comparison -------------------------------------------------------------------------------


def write_comparison(runs: Sequence[RunData], path: Path) -> Path:
    """Coverage, QD score and max fitness of ``runs`` overlaid, against evaluations and
    run time, into the PNG ``path``."""
    if len(runs) < 2:
        raise ValueError(f"compare: needs at least 2 runs, got {len(runs)}")
    figure = _figure(13.0, 7.0)
    axes = figure.subplots(2, 3)
    columns = (("coverage", "coverage (%)", 100.0), ("qd_score", "QD score", 1.0),
               ("max_fitness", "max fitness", 1.0))  # fmt: skip
    for run in runs:
        m = run.metrics
        for col, (name, title, scale) in enumerate(columns):
            for row, x in enumerate((m["evaluations"], _minutes(m["run_time_s"]))):
                axes[row, col].plot(x, m[name] * scale, label=run.label)
                axes[row, col].set_ylabel(title)
    for col in range(3):
        axes[0, col].set_xlabel("real evaluations")
        axes[1, col].set_xlabel("run time (min)")
        for row in range(2):
            axes[row, col].grid(alpha=0.3)
    axes[0, 0].legend(fontsize="small")
    figure.suptitle(f"{len(runs)} runs compared")
    path.parent.mkdir(parents=True, exist_ok=True)
    return _save(figure, path)
