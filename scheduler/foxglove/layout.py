"""The Foxglove layout shipped with rfqd-rt, built with ``foxglove-sdk``'s layout types.

:func:`rfqd_layout` arranges, for one robot: a 3D panel (the URDF from
``<prefix>/robot_description`` moved by ``<prefix>/tf``; zones, trail, archive and
candidates from their ``SceneUpdate`` channels; fixed frame ``run``, following the body),
plots of each execution's tick lateness, the QD score and the coverage, the log
(``<prefix>/log``) and the raw fields of the last ``/episode``.
``scheduler/foxglove/rfqd-rt.layout.json`` is :func:`layout_json` of the default robot
name (a test keeps the two equal); ``rfqd-rt foxglove --layout FILE --name NAME`` writes
one for any other name.
"""

from __future__ import annotations

from pathlib import Path

import foxglove.layouts as fl

from scheduler.foxglove.scene import ROOT_FRAME, foxglove_prefix

__all__ = ["SHIPPED_LAYOUT", "layout_json", "rfqd_layout"]

SHIPPED_LAYOUT = Path(__file__).with_name("rfqd-rt.layout.json")


def _path(topic: str, field: str) -> str:
    """A Foxglove message path; the topic quoted (ours hold slashes and dashes)."""
    return f'"{topic}".{field}'


def rfqd_layout(robot: str) -> fl.Layout:
    """The layout of ``robot``'s channels (module docstring)."""
    views = foxglove_prefix(robot)
    keys = f"rfqd/{robot}"
    scene = {
        f"{views}/{name}": fl.BaseRendererSceneUpdateTopicSettings(visible=True)
        for name in ("zones", "trail", "archive", "candidates")
    }
    three_d = fl.ThreeDeePanel(
        title=f"{robot}: robot, zones, trail, archive",
        config=fl.ThreeDeeConfig(
            fixed_frame=ROOT_FRAME, follow_tf=ROOT_FRAME, follow_mode="follow-none",
            layers={
                "grid": fl.BaseRendererGridLayerSettings(),
                "urdf": fl.BaseRendererUrdfLayerSettings(
                    source_type="topic", topic=f"{views}/robot_description",
                    control_mode="transforms", fallback_color="#c0c0c0",
                ),
            },
            topics=scene,  # type: ignore[arg-type]
        ),
    )  # fmt: skip

    def plot(title: str, topic: str, fields: list[tuple[str, str]]) -> fl.PlotPanel:
        return fl.PlotPanel(
            title=title,
            config=fl.PlotConfig(
                paths=[fl.PlotSeries(value=_path(topic, f), label=label) for f, label in fields]
            ),
        )

    plots = fl.SplitContainer(
        direction="column",
        items=[
            fl.SplitItem(content=plot("tick lateness per execution (s)", f"{keys}/episode",
                                      [("max_lateness_s", "max lateness (s)"),
                                       ("missed_ticks", "missed ticks")])),
            fl.SplitItem(content=plot("QD score", f"{keys}/archive", [("qd_score", "QD score")])),
            fl.SplitItem(content=plot("coverage", f"{keys}/archive", [("coverage", "coverage")])),
        ],
    )  # fmt: skip
    side = fl.SplitContainer(
        direction="column",
        items=[
            fl.SplitItem(
                proportion=1,
                content=fl.LogPanel(title="executions and safety", config=fl.LogConfig(
                    topic_to_render=f"{views}/log")),
            ),
            fl.SplitItem(
                proportion=1,
                content=fl.RawMessagesPanel(title="last execution", config=fl.RawMessagesConfig(
                    topic_path=f'"{keys}/episode"', expansion="all")),
            ),
        ],
    )  # fmt: skip
    return fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[
                fl.SplitItem(proportion=2, content=three_d),
                fl.SplitItem(proportion=1, content=plots),
                fl.SplitItem(proportion=1, content=side),
            ],
        )
    )


def layout_json(robot: str) -> str:
    """:func:`rfqd_layout` as the JSON Foxglove imports (Layouts -> Import from file)."""
    return rfqd_layout(robot).to_json() + "\n"
