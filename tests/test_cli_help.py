"""`trinav <command> --help` answers the question where it is asked: every command and every
option has a help text, and the global --log-level works after the command as well."""

from __future__ import annotations

import argparse
import os
import re
import subprocess

import pytest
from conftest import REPO, trinav_cmd

from trinav.cli import build_parser


def _commands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


COMMANDS = sorted(_commands())


def _help(*args: str) -> str:
    env = {**os.environ, "COLUMNS": "100"}  # argparse wraps at the terminal's width
    done = subprocess.run(trinav_cmd(*args), capture_output=True, text=True, timeout=60, env=env, check=False)
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""
    return done.stdout


def _entries(text: str) -> dict[str, bool]:
    """Each argument's invocation in an argparse help page → whether a help text follows.

    argparse writes an entry as "  INVOCATION  help" or, when the invocation is long,
    "  INVOCATION" with the help on the next line, indented further (column 24)."""
    lines = text.splitlines()
    entries: dict[str, bool] = {}
    for i, line in enumerate(lines):
        indent = len(line) - len(line.lstrip())
        if indent not in (2, 4) or not line.strip():  # options at 2, commands at 4; usage deeper
            continue
        parts = re.split(r"\s{2,}", line.strip(), maxsplit=1)
        nxt = lines[i + 1] if i + 1 < len(lines) else ""
        entries[parts[0]] = len(parts) == 2 or len(nxt) - len(nxt.lstrip()) > indent + 2
    return entries


def test_the_command_list_names_every_command_with_a_help_text() -> None:
    entries = _entries(_help("--help"))
    for name in COMMANDS:
        assert entries.get(name) is True, f"trinav --help: {name!r} has no help text"
    assert entries.get("--log-level {debug,info,warning,error}") is True


@pytest.mark.parametrize("command", COMMANDS)
def test_every_option_of_every_command_has_a_help_text(command: str) -> None:
    text = _help(command, "--help")
    entries = _entries(text)
    parser = _commands()[command]
    arguments = [a for a in parser._actions if a.help != argparse.SUPPRESS]
    assert len(arguments) >= 2  # --help and --log-level at least
    for action in arguments:
        first = action.option_strings[0] if action.option_strings else action.dest
        shown = [inv for inv in entries if re.split(r"[ ,]", inv)[0] == first]
        assert shown, f"trinav {command} --help does not list {first}:\n{text}"
        assert entries[shown[0]], f"trinav {command} --help: {first} has no help text:\n{text}"
        assert action.help, f"trinav {command}: {first} has no help text"


def test_the_entry_parser_sees_a_missing_help_text() -> None:
    """The check above must be able to fail."""
    page = "options:\n  -h, --help  show this help message and exit\n  --config CONFIG\n  --json  x\n"
    assert _entries(page) == {"-h, --help": True, "--config CONFIG": False, "--json": True}
    wrapped = "options:\n  --config CONFIG, -c CONFIG\n                        the file\n  --x X\n"
    assert _entries(wrapped) == {"--config CONFIG, -c CONFIG": True, "--x X": False}


@pytest.mark.parametrize(
    ("argv", "level"),
    [
        (["check-config", "c.toml"], "info"),
        (["--log-level", "debug", "check-config", "c.toml"], "debug"),
        (["check-config", "c.toml", "--log-level", "warning"], "warning"),
        (["check-config", "--log-level", "error", "c.toml"], "error"),
        (["--log-level", "debug", "check-config", "c.toml", "--log-level", "error"], "error"),
        (["analyze", "-c", "c.toml", "a.nmea", "b.nmea", "--log-level", "debug"], "debug"),
    ],
)
def test_log_level_before_or_after_the_command(argv: list[str], level: str) -> None:
    assert build_parser().parse_args(argv).log_level == level


def test_log_level_after_the_command_end_to_end() -> None:
    ok = subprocess.run(
        trinav_cmd("check-config", str(REPO / "config" / "trinav.toml"), "--log-level", "debug"),
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert ok.returncode == 0, ok.stderr
    assert "OK" in ok.stdout
    bad = subprocess.run(
        trinav_cmd("check-config", "c.toml", "--log-level", "loud"),
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert bad.returncode == 2
    assert "invalid choice: 'loud'" in bad.stderr
    assert "Traceback" not in bad.stderr
