"""Test data: the fixture scenarios simulated (cached per name, duration and seed), the paper scenario with its
master frame = LVLH, and the long-run switch (VISNAV_LONG=1) the filter tests share."""

from __future__ import annotations

import functools
import os
import tomllib
from pathlib import Path

from visnav_lab.nav.scenario import Scenario, parse_scenario
from visnav_lab.nav.simulate import Simulation, simulate

SCENARIOS = Path(__file__).resolve().parents[2] / "fixtures" / "scenarios"
LONG = os.environ.get("VISNAV_LONG") == "1"


@functools.lru_cache(maxsize=8)
def scenario(name: str) -> Scenario:
    """fixtures/scenarios/NAME parsed."""
    return parse_scenario(tomllib.loads((SCENARIOS / name).read_text()))


@functools.lru_cache(maxsize=8)
def sim(name: str, duration_s: float, seed: int) -> Simulation:
    """fixtures/scenarios/NAME simulated for ``duration_s`` with ``seed`` (cached: do not change its arrays)."""
    return simulate(scenario(name), duration_s=duration_s, seed=seed)


def lvlh_paper_scenario() -> Scenario:
    """The paper scenario with the master frame = LVLH (whatever paper.toml's [master] attitude says)."""
    doc = tomllib.loads((SCENARIOS / "paper.toml").read_text())
    doc["master"]["attitude"] = "lvlh"
    return parse_scenario(doc)


def lvlh_paper(duration_s: float, seed: int) -> Simulation:
    """:func:`lvlh_paper_scenario` simulated (not cached)."""
    return simulate(lvlh_paper_scenario(), duration_s=duration_s, seed=seed)
