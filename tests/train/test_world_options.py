"""The world options of ``aeroground run`` and ``compare`` (:mod:`train.world_options`): the
room and the Watcher's link reach the env and the shield; bad values are one-line errors."""

from __future__ import annotations

import contextlib
import io
import json

import pytest

from shields.link import LinkConfig
from train.cli import build_parser, main
from train.world_options import env_config_from_args, shield_config_from_args


@pytest.mark.parametrize("command", ["run", "compare"])
def test_room_and_link_options_reach_the_configs(command) -> None:
    args = build_parser().parse_args([command, "--pairs", "3", "--room-size", "9,3",
                                      "--latency", "2", "--loss", "0.3"])
    assert env_config_from_args(args).room_size == (9.0, 3.0)
    assert env_config_from_args(args).room_extent == (9.0, 3.0)
    assert shield_config_from_args(args).link == LinkConfig(latency=2, loss=0.3)
    defaults = build_parser().parse_args([command])
    assert env_config_from_args(defaults).room_size is None
    assert shield_config_from_args(defaults).link.ideal


def test_a_late_link_reaches_the_episodes_shield() -> None:
    """The run's summary reads the data's age from the shield's reports: 0 on the ideal link,
    at least the latency on a late one."""
    ages = {}
    for latency in ("0", "3"):
        buffer = io.StringIO()
        with contextlib.redirect_stdout(buffer):
            assert main(["run", "--pairs", "2", "--uav-model", "kinematic", "--max-cycles", "40",
                         "--latency", latency, "--json"]) == 0
        ages[latency] = json.loads(buffer.getvalue())["summary"]["age_max"]
    assert ages["0"] == 0
    assert ages["3"] >= 3


@pytest.mark.parametrize(("argv", "message"), [
    (["--room-size", "5,5"], "room_size (5.0, 5.0) holds 1 cells"),
    (["--room-size", "9"], "--room-size: expected LX,LY"),
    (["--loss", "1"], "--loss: must be a probability in [0, 1)"),
    (["--latency", "-1"], "link.latency must be an integer >= 0"),
])
def test_bad_world_options_are_one_line_errors(argv, message, capsys) -> None:
    try:  # the parser's errors exit, the configs' are returned
        code = main(["run", "--pairs", "3", "--episodes", "1", *argv])
    except SystemExit as exit_:
        code = exit_.code
    assert code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
