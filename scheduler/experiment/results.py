"""An experiment's results from its folder alone: the tidy tables, the paper's table, the
figures and a dated results record.

- ``results.csv``: one row per cell and per k (real evaluations): the QD score, coverage,
  max fitness and robot time at k, and the cell's own figures (evaluations, falls, zone
  exits, tipping stops, duty cycle, time recovering, the picks' error, the robot minutes to
  the experiment's threshold QD score);
- ``trials.csv``: one row per navigation trial;
- ``table.md``: the paper's table (medians over seeds, with ranges), the model's picks and
  the mazes;
- ``progress.png``, ``navigation.png``; each cell's own report;
- ``<date>-<experiment>.md``: the record for ``docs/results/``, naming the commit that ran
  the cells, the experiment file's digest and the hosts, with a headline table the README
  copies (:func:`update_readme_headline`).
"""

# Long module: the tidy tables, the paper's table, the figures and the record of one folder.

from __future__ import annotations

import csv
import datetime
import json
import math
import re
import statistics
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from scheduler.experiment.cell import EXPERIMENT_FILE, read_record
from scheduler.experiment.spec import ExperimentError, ExperimentSpec, parse_experiment

__all__ = ["CellResult", "ExperimentResults", "load_results", "update_readme_headline"]

QD_AT = (10, 25, 50, 100, 200, 400, 600, 1000, 1400)  # real evaluations: the QD score read
CELL_COLUMNS = (
    "experiment", "variant", "seed", "k", "qd_score", "coverage", "max_fitness",
    "robot_time_s", "evaluations", "executions", "stop_reason", "falls", "zone_exits",
    "tipping_stops", "tipping_share", "tipping_stops_per_hour", "duty_cycle", "recovering",
    "picks_median_error_m", "picks_error_per_disagreement", "minutes_to_threshold",
)  # fmt: skip
TRIAL_COLUMNS = (
    "experiment", "variant", "seed", "case", "trial", "success", "actions", "collisions",
    "fell", "tip_preemptions", "distance_to_goal_m", "stop_reason",
)  # fmt: skip


@dataclass
class CellResult:
    """What one finished cell's run folder and record hold."""

    variant: str
    seed: int
    figures: dict[str, Any]
    record: dict[str, Any]
    curve: dict[str, np.ndarray]  # evaluations, qd_score, coverage, max_fitness, run_time_s
    trials: dict[str, list[dict[str, str]]] = field(default_factory=dict)  # case -> rows


@dataclass
class ExperimentResults:
    spec: ExperimentSpec
    folder: Path
    meta: dict[str, Any]
    cells: list[CellResult]
    missing: list[str]  # cells not done (yet)

    def of(self, variant: str) -> list[CellResult]:
        return [c for c in self.cells if c.variant == variant]


def load_results(folder: Path) -> ExperimentResults:
    """Read an experiment's folder: every cell done so far (a half-done grid is fine).

    Raises:
        ExperimentError: ``folder`` is not an experiment's folder.
    """
    marker = folder / EXPERIMENT_FILE
    try:
        meta = json.loads(marker.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        raise ExperimentError(
            f"{folder}: not an experiment's folder (no {EXPERIMENT_FILE})"
        ) from None
    spec = parse_experiment(meta["text"], source=f"{marker} (its experiment file)")
    cells, missing = [], []
    for cell in spec.cells():
        record = read_record(folder, cell.name)
        run_dir = folder / "cells" / cell.name
        if record.get("status") != "done" or not (run_dir / "metrics.csv").is_file():
            missing.append(cell.name)
            continue
        figures, curve = cell_figures(run_dir, spec.threshold_qd_score)
        result = CellResult(cell.variant, cell.seed, figures, record, curve)
        for case, done in record.get("navigation", {}).items():
            if "folder" in done:
                result.trials[case] = _read_csv(folder / done["folder"] / "results.csv")
        cells.append(result)
    return ExperimentResults(spec, folder, meta, cells, missing)


def _read_csv(path: Path) -> list[dict[str, str]]:
    try:
        with path.open(encoding="utf-8") as f:
            return list(csv.DictReader(f))
    except OSError:
        return []


def cell_figures(
    run_dir: Path, threshold: float | None = None
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """What a finished run's metrics, recording and checkpoint say: its figures, and its
    curve (per execution: evaluations, QD score, coverage, max fitness, run time)."""
    from replay.prediction_accuracy import picks_from
    from replay.report import safety_rates
    from replay.run_data import load_run
    from rfqd_rt.config import parse_config

    run = load_run(run_dir)
    m = run.metrics
    evaluations, qd = m["evaluations"], m["qd_score"]
    end_s = float(np.nanmax(m["run_time_s"])) if len(evaluations) else 0.0
    durations = m["end_s"] - m["start_s"]
    executing = float(np.nansum(durations))
    recovering = float(np.nansum(durations[np.array(run.modes) == "recover"]))
    rates = safety_rates(run)
    defaults = parse_config("").imagination
    picks = picks_from(
        [e.model_dump() for e in run.episodes], 100,
        window=max(defaults.calibration_window, 1), min_picks=defaults.calibration_min_picks,
    )  # fmt: skip
    executions = len(evaluations)
    tipping = int(rates["tip preemptions"])
    reached = np.flatnonzero(qd >= threshold) if threshold is not None else np.array([])
    stop = json.loads((run_dir / "stopped.json").read_text()) if (
        run_dir / "stopped.json").is_file() else {}  # fmt: skip
    figures = {
        "executions": executions,
        "evaluations": int(evaluations[-1]) if executions else 0,
        "stop_reason": stop.get("stop_reason", ""),
        "run_time_s": end_s,
        "duty_cycle": executing / end_s if end_s > 0 else math.nan,
        "recovering": recovering / end_s if end_s > 0 else math.nan,  # share of run time
        "falls": int(rates["falls"]),
        "zone_exits": int(rates["zone exits"]),
        "tipping_stops": tipping,
        "tipping_share": tipping / executions if executions else math.nan,
        "tipping_stops_per_hour": tipping / (end_s / 3600) if end_s > 0 else math.nan,
        "final_qd_score": float(qd[-1]) if executions else 0.0,
        "final_coverage": float(m["coverage"][-1]) if executions else 0.0,
        "picks_median_error_m": picks.median_error_m if picks else math.nan,
        "picks_error_per_disagreement": picks.median_ratio if picks else math.nan,
        "picks_error_per_expected_error": picks.median_calibrated_ratio if picks else math.nan,
        "picks": picks.picks if picks else 0,
        # robot minutes until the QD score first reaches the experiment's threshold
        "minutes_to_threshold": (
            float(m["run_time_s"][reached[0]]) / 60 if len(reached) else math.nan
        ),
    }  # fmt: skip
    curve = {k: np.asarray(m[k], dtype=float) for k in
             ("evaluations", "qd_score", "coverage", "max_fitness", "run_time_s")}  # fmt: skip
    return figures, curve


def at_k(curve: dict[str, np.ndarray], k: int) -> dict[str, float] | None:
    """The curve's values at the k-th real evaluation (None: not reached)."""
    reached = np.flatnonzero(curve["evaluations"] >= k)
    if not len(reached):
        return None
    i = reached[0]
    return {name: float(values[i]) for name, values in curve.items()}


def write_tidy(results: ExperimentResults) -> list[Path]:
    """``results.csv`` and ``trials.csv`` in the experiment's folder."""
    rows, trials = [], []
    for cell in results.cells:
        f = cell.figures
        for k in QD_AT:
            point = at_k(cell.curve, k)
            if point is None:
                continue
            rows.append({
                "experiment": results.spec.name, "variant": cell.variant, "seed": cell.seed,
                "k": k, "qd_score": point["qd_score"], "coverage": point["coverage"],
                "max_fitness": point["max_fitness"], "robot_time_s": point["run_time_s"],
                **{c: f[c] for c in CELL_COLUMNS[8:]},
            })  # fmt: skip
        for case, case_rows in cell.trials.items():
            for trial in case_rows:
                trials.append({
                    "experiment": results.spec.name, "variant": cell.variant, "seed": cell.seed,
                    "case": case, **{c: trial.get(c, "") for c in TRIAL_COLUMNS[4:]},
                })  # fmt: skip
    written = []
    for name, columns, data in (("results.csv", CELL_COLUMNS, rows),
                                ("trials.csv", TRIAL_COLUMNS, trials)):  # fmt: skip
        path = results.folder / name
        tmp = path.with_name(f".{name}.tmp")
        with tmp.open("w", newline="", encoding="utf-8") as f:
            writer = csv.DictWriter(f, fieldnames=columns)
            writer.writeheader()
            writer.writerows(data)
        tmp.replace(path)
        written.append(path)
    return written


def median_range(values: Sequence[float], fmt: str = "{:.0f}") -> str:
    """``median (min-max)`` of the finite ``values``; ``-`` if none."""
    finite = [v for v in values if v is not None and math.isfinite(v)]
    if not finite:
        return "-"
    med = fmt.format(statistics.median(finite))
    if len(finite) == 1:
        return med
    return f"{med} ({fmt.format(min(finite))}-{fmt.format(max(finite))})"


def _qd_at(cells: list[CellResult], k: int) -> str:
    values = [p["qd_score"] for c in cells if (p := at_k(c.curve, k)) is not None]
    return median_range(values, "{:.1f}")


def headline_table(results: ExperimentResults) -> list[str]:
    """The README's headline: per variant, the cells' medians (min-max)."""
    lines = [
        "| variant | seeds | evaluations | falls, zone exits | tipping stops / executions "
        "| time recovering | QD score at 100 | QD score at 400 |",
        "|---|---|---|---|---|---|---|---|",
    ]  # fmt: skip
    for variant in results.spec.variants:
        cells = results.of(variant.name)
        if not cells:
            continue
        f = [c.figures for c in cells]
        lines.append(
            f"| {variant.name} | {len(cells)} | "
            f"{median_range([x['evaluations'] for x in f], '{:g}')} | "
            f"{sum(x['falls'] for x in f)}, {sum(x['zone_exits'] for x in f)} | "
            f"{median_range([100 * x['tipping_share'] for x in f], '{:.1f}')} % | "
            f"{median_range([100 * x['recovering'] for x in f], '{:.1f}')} % | "
            f"{_qd_at(cells, 100)} | {_qd_at(cells, 400)} |"
        )
    return lines


def paper_table(results: ExperimentResults) -> str:
    """The paper's table and the picks' and the mazes' tables, as Markdown."""
    spec = results.spec
    lines = [
        f"Experiment {spec.name}: seeds {list(spec.seeds)}, {spec.hours:g} h per cell"
        + (f", at most {spec.evaluations} evaluations" if spec.evaluations else "")
        + "".join(f", {o}" for o in spec.overrides)
        + "; median over seeds (min-max); falls and zone exits summed over the cells.",
        "",
        "| variant | cells | executions | ended by | falls | zone exits | tipping stops "
        "(per robot-hour) | tipping stops / executions | duty cycle | time recovering | "
        + " | ".join(f"QD@{k}" for k in QD_AT) + " | final coverage | robot minutes to "
        f"QD score {spec.threshold_qd_score or '-'} |",
        "|---" * (12 + len(QD_AT)) + "|",
    ]  # fmt: skip
    for variant in spec.variants:
        cells = results.of(variant.name)
        if not cells:
            continue
        f = [c.figures for c in cells]
        ended: dict[str, int] = {}
        for x in f:
            ended[x["stop_reason"]] = ended.get(x["stop_reason"], 0) + 1
        lines.append(
            f"| {variant.name} | {len(cells)} | {median_range([x['executions'] for x in f])} | "
            f"{'; '.join(f'{n}x {r}' for r, n in ended.items())} | "
            f"{sum(x['falls'] for x in f)} | {sum(x['zone_exits'] for x in f)} | "
            f"{median_range([x['tipping_stops'] for x in f])} "
            f"({median_range([x['tipping_stops_per_hour'] for x in f], '{:.1f}')}) | "
            f"{median_range([100 * x['tipping_share'] for x in f], '{:.1f}')} % | "
            f"{median_range([x['duty_cycle'] for x in f], '{:.2f}')} | "
            f"{median_range([100 * x['recovering'] for x in f], '{:.1f}')} % | "
            + " | ".join(_qd_at(cells, k) for k in QD_AT)
            + f" | {median_range([100 * x['final_coverage'] for x in f], '{:.1f}')} % | "
            f"{median_range([x['minutes_to_threshold'] for x in f], '{:.1f}')} |"
        )
    lines += _picks_table(results) + _paired_table(results) + _navigation_table(results)
    if results.missing:
        lines += ["", f"Not done (yet): {', '.join(results.missing)}."]
    return "\n".join(lines) + "\n"


def _picks_table(results: ExperimentResults) -> list[str]:
    with_picks = [v.name for v in results.spec.variants
                  if any(c.figures["picks"] for c in results.of(v.name))]  # fmt: skip
    if not with_picks:
        return []
    lines = ["", "The model's picks from the 100th execution on:", "",
             "| variant | picks | median error | error / disagreement | error / expected error |",
             "|---|---|---|---|---|"]  # fmt: skip
    for name in with_picks:
        f = [c.figures for c in results.of(name) if c.figures["picks"]]
        lines.append(
            f"| {name} | {median_range([x['picks'] for x in f])} | "
            f"{median_range([100 * x['picks_median_error_m'] for x in f], '{:.1f}')} cm | "
            f"{median_range([x['picks_error_per_disagreement'] for x in f], '{:.2f}')} | "
            f"{median_range([x['picks_error_per_expected_error'] for x in f], '{:.2f}')} |"
        )
    return lines


def paired_ratios(mine: list[CellResult], theirs: list[CellResult], k: int) -> list[float]:
    """Per seed both reached k with a score: my QD score at k over theirs."""
    by_seed = {c.seed: at_k(c.curve, k) for c in theirs}
    ratios = []
    for cell in mine:
        own, other = at_k(cell.curve, k), by_seed.get(cell.seed)
        if own is not None and other is not None and other["qd_score"] > 0:
            ratios.append(own["qd_score"] / other["qd_score"])
    return ratios


def _paired_table(results: ExperimentResults) -> list[str]:
    """The first variant's QD score at k over each other's, paired by seed: the median
    ratio (range) and the seeds it is higher in."""
    first, *others = [v.name for v in results.spec.variants if results.of(v.name)] or [""]
    if not others:
        return []
    mine = results.of(first)
    lines = ["", f"{first}'s QD score at k over each variant's, paired by seed: median "
             "(min-max), seeds higher of seeds paired.", "",
             "| over | " + " | ".join(f"k = {k}" for k in QD_AT) + " |",
             "|---" * (1 + len(QD_AT)) + "|"]  # fmt: skip
    for other in others:
        cells = []
        for k in QD_AT:
            ratios = paired_ratios(mine, results.of(other), k)
            won = sum(r > 1 for r in ratios)
            cells.append(f"{median_range(ratios, '{:.2f}')}, {won}/{len(ratios)}"
                         if ratios else "-")  # fmt: skip
        lines.append(f"| {other} | " + " | ".join(cells) + " |")
    return lines


def _navigation_table(results: ExperimentResults) -> list[str]:
    cases = list(dict.fromkeys(case for c in results.cells for case in c.trials))
    if not cases:
        return []
    lines = ["", "Navigation: goals reached / trials over the seeds, median actions, falls.",
             "", "| variant | " + " | ".join(cases) + " |",
             "|---" * (1 + len(cases)) + "|"]  # fmt: skip
    for variant in results.spec.variants:
        cells = results.of(variant.name)
        if not cells:
            continue
        row = []
        for case in cases:
            trials = [t for c in cells for t in c.trials.get(case, [])]
            if not trials:
                row.append("-")
                continue
            hits = sum(t.get("success") in ("1", "True", "true") for t in trials)
            actions = statistics.median(int(t["actions"]) for t in trials)
            falls = sum(t.get("fell") == "1" for t in trials)
            row.append(f"{hits}/{len(trials)}, {actions:g}" + (f", {falls} fell" if falls else ""))
        lines.append(f"| {variant.name} | " + " | ".join(row) + " |")
    return lines


def write_figures(results: ExperimentResults) -> list[Path]:
    """``progress.png`` (every cell overlaid) and each cell's report."""
    from replay.report import write_comparison, write_report
    from replay.run_data import load_run

    runs = [load_run(results.folder / "cells" / f"{c.variant}-s{c.seed}") for c in results.cells]
    written = [p for run in runs for p in write_report(run)]
    if len(runs) >= 2:
        written.append(write_comparison(runs, results.folder / "progress.png"))
    return written


def hosts_of(results: ExperimentResults) -> list[str]:
    return sorted({str(c.record.get("host")) for c in results.cells if c.record.get("host")})


def results_record(results: ExperimentResults, *, commit_now: str, command: str) -> str:
    """The dated record of the experiment for ``docs/results/`` (Markdown)."""
    meta = results.meta
    today = datetime.date.today().isoformat()
    head = [
        f"# Experiment {results.spec.name}: {len(results.cells)} cells", "",
        "| | |", "|---|---|",
        f"| date | {today} (cells started {meta.get('started', '?')}) |",
        f"| command | `rfqd-rt experiment run {command}`, then `rfqd-rt experiment table` |",
        f"| commit | {meta.get('commit', 'unknown')} (the cells); {commit_now} (this table) |",
        f"| host | {', '.join(hosts_of(results)) or '-'} (the workers that ran the cells) |",
        f"| experiment file | digest {results.spec.digest} |", "",
        "Generated from the experiment's folder by `rfqd-rt experiment table`.", "",
        "## Headline", "", *headline_table(results), "", "## Table", "",
    ]  # fmt: skip
    return (
        "\n".join(head)
        + paper_table(results)
        + "\n## The experiment file\n\n```toml\n"
        + (results.spec.text.rstrip() + "\n```\n")
    )


def record_name(results: ExperimentResults) -> str:
    return f"{datetime.date.today().isoformat()}-{results.spec.name}.md"


_HEADLINE = re.compile(r"(<!-- headline: )(\S+)( -->\n)(?:\|.*\n)+(<!-- headline: end -->)")


def update_readme_headline(readme: Path, record: Path) -> None:
    """Replace the README's headline table by ``record``'s (its ``## Headline``).

    Raises:
        ExperimentError: the README has no headline block, or the record no headline.
    """
    text = readme.read_text(encoding="utf-8")
    body = record.read_text(encoding="utf-8")
    if "## Headline" not in body:
        raise ExperimentError(f"{record}: no '## Headline' table")
    table = [line for line in body.split("## Headline", 1)[1].splitlines()[1:] if line][:]
    table = table[: next((i for i, line in enumerate(table) if not line.startswith("|")), None)]
    relative = record.resolve().relative_to(readme.resolve().parent)
    replacement = rf"\g<1>{relative}\g<3>" + "\n".join(table).replace("\\", "\\\\") + r"\n\g<4>"
    new, count = _HEADLINE.subn(replacement, text)
    if count != 1:
        raise ExperimentError(f"{readme}: no '<!-- headline: FILE -->' block to replace")
    readme.write_text(new, encoding="utf-8")
