"""SimConfig: the alvar mode is opt-in, recorded, and read back from older sim.json files."""

from __future__ import annotations

from pathlib import Path

import pytest

from tools.cli.sim import build_parser
from tools.errors import ToolError
from tools.sim.config import AlvarMode, SimConfig


def test_the_alvar_mode_defaults_to_independent_flips() -> None:
    assert SimConfig().alvar_mode is AlvarMode.INDEPENDENT
    assert build_parser().parse_args(["--out", "x"]).alvar_mode == "independent"


def test_bundle_mode_round_trips_through_the_recorded_config() -> None:
    config = SimConfig(seed=11, alvar=True, alvar_mode=AlvarMode.BUNDLE)
    assert SimConfig.from_dict(config.to_dict()) == config


def test_a_config_recorded_before_alvar_modes_existed_reads_as_independent() -> None:
    data = SimConfig(alvar=True).to_dict()
    del data["alvar_mode"]
    assert SimConfig.from_dict(data).alvar_mode is AlvarMode.INDEPENDENT


def test_bundle_mode_without_the_alvar_stream_is_refused() -> None:
    with pytest.raises(ToolError, match="alvar"):
        SimConfig(alvar_mode=AlvarMode.BUNDLE)


def test_the_cli_takes_the_alvar_mode(tmp_path: Path) -> None:
    args = build_parser().parse_args(["--alvar", "--alvar-mode", "bundle",
                                      "--out", str(tmp_path)])
    assert AlvarMode(args.alvar_mode) is AlvarMode.BUNDLE
