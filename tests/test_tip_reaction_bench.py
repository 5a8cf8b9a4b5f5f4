"""bench/tip_reaction.py: controllers stopped for tipping, run again from standing."""

from __future__ import annotations

import dataclasses

import numpy as np
from conftest import FLIPPER, bench_module

from rfqd_rt.config import parse_config

# The controller the 2-hour concurrent RF-QD cell (compute scale 2.95, seed 0) fell from,
# 0.2 s after the watchdog stopped it for tipping (rounded to 4 decimals, as it still does).
FALLER = [
    0.974, 0.3719, 0.249, 0.9137, 0.1133, 0.8848, 0.4809, 0.8384, 0.7168, 0.96, 0.6754, 0.629,
    1.0, 0.0528, 0.6065, 0.9247, 0.9517, 0.4425, 0.9676, 0.4759, 0.5002, 0.9183, 0.5102, 0.5955,
]  # fmt: skip


def test_a_stopped_tip_a_fall_and_a_walk_are_told_apart() -> None:
    tip = bench_module("tip_reaction")
    config = parse_config("", [])
    assert tip.replay_one(config, np.array(FLIPPER)) == (True, False)  # caught, it stood
    assert tip.replay_one(config, np.array(FALLER)) == (True, True)  # caught, fell all the same
    assert tip.replay_one(config, np.full(24, 0.5)) == (False, False)  # it just walks
    off = dataclasses.replace(
        config, watchdog=dataclasses.replace(config.watchdog, tip_horizon_s=0.0)
    )
    assert tip.replay_one(off, np.array(FLIPPER)) == (False, True)  # without the rule it falls
    counted = tip.replay_from_standing(config, [np.array(FLIPPER), np.array(FALLER)])
    assert (counted.controllers, counted.tipped, counted.falls) == (2, 2, 1)
