"""Journal and human log formats, journal detection, and the rate limit on a fake clock."""

from __future__ import annotations

import io
import logging
import os
import re
from collections.abc import Iterator
from pathlib import Path

import pytest

from trinav.service.logs import HANDLER_NAME, RateLimitFilter, journal_attached, setup_logging


class FakeClock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


class Lines(logging.Handler):
    """Keeps each formatted record; the filter under test sits on it as on the real handler."""

    def __init__(self) -> None:
        super().__init__()
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(self.format(record))


@pytest.fixture
def root_logger() -> Iterator[logging.Logger]:
    """The root logger, restored afterwards (setup_logging changes it)."""
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    yield root
    for handler in root.handlers[:]:
        if handler not in handlers:
            root.removeHandler(handler)
            handler.close()
    root.setLevel(level)


def _limited(
    name: str, clock: FakeClock, interval: float = 10.0, burst: int = 5
) -> tuple[logging.Logger, Lines]:
    logger = logging.getLogger(name)
    logger.propagate = False
    logger.setLevel(logging.DEBUG)
    lines = Lines()
    lines.addFilter(RateLimitFilter(interval, burst, clock))
    logger.handlers[:] = [lines]
    return logger, lines


def test_warning_every_100ms_gives_burst_lines_per_interval() -> None:
    clock = FakeClock()
    logger, out = _limited("trinav.test.flood", clock, interval=10.0, burst=5)
    for tick in range(250):  # 25 s; tick / 10 keeps the times exact (10.0, 20.0)
        clock.now = tick / 10
        logger.warning("port %s lost", "/dev/ttyUSB0")
    plain = "port /dev/ttyUSB0 lost"
    summary = plain + " (suppressed 95 similar messages in the last 10.0 s)"
    # windows [0, 10), [10, 20): 5 lines and 95 suppressed each; [20, 25): 5 lines, 45 pending
    assert out.lines == [plain] * 5 + [summary] + [plain] * 4 + [summary] + [plain] * 4


def test_suppressed_count_shows_on_the_next_message_after_a_quiet_spell() -> None:
    clock = FakeClock()
    logger, out = _limited("trinav.test.quiet", clock, interval=10.0, burst=2)
    for _ in range(5):
        logger.error("checksum bad")
    clock.now = 63.5
    logger.error("checksum bad")
    assert out.lines == ["checksum bad"] * 2 + [
        "checksum bad (suppressed 3 similar messages in the last 63.5 s)"
    ]


def test_limit_is_per_logger_and_per_template() -> None:
    clock = FakeClock()
    logger, out = _limited("trinav.test.keys", clock, burst=1)
    other = logging.getLogger("trinav.test.keys.other")
    for port in ("a", "b", "c"):  # same template, other argument: same key
        logger.warning("port %s lost", port)
        logger.warning("timeout on %s", port)
        other.warning("port %s lost", port)  # propagates to the same handler, other logger name
    assert out.lines == ["port a lost", "timeout on a", "port a lost"]


def test_rate_limit_rejects_nonsense() -> None:
    with pytest.raises(ValueError):
        RateLimitFilter(burst=0)
    with pytest.raises(ValueError):
        RateLimitFilter(interval=0)


def test_journal_format_has_syslog_prefixes_and_no_time(root_logger: logging.Logger) -> None:
    stream = io.StringIO()
    setup_logging("debug", force_journal=True, stream=stream)
    log = logging.getLogger("trinav.test.journal")
    log.debug("d")
    log.info("i")
    log.warning("w")
    log.error("e")
    log.critical("c")
    assert stream.getvalue().splitlines() == [
        "<7>trinav.test.journal: d",
        "<6>trinav.test.journal: i",
        "<4>trinav.test.journal: w",
        "<3>trinav.test.journal: e",
        "<2>trinav.test.journal: c",
    ]


def test_journal_traceback_lines_keep_the_priority(root_logger: logging.Logger) -> None:
    stream = io.StringIO()
    setup_logging("info", force_journal=True, stream=stream)
    try:
        raise RuntimeError("boom")
    except RuntimeError:
        logging.getLogger("trinav.test.journal").exception("driver died")
    lines = stream.getvalue().splitlines()
    assert lines[0] == "<3>trinav.test.journal: driver died"
    assert lines[-1] == "<3>RuntimeError: boom"
    assert len(lines) > 3
    assert all(line.startswith("<3>") for line in lines)


def test_human_format_has_time_and_level(root_logger: logging.Logger) -> None:
    stream = io.StringIO()
    setup_logging("info", force_journal=False, stream=stream)
    log = logging.getLogger("trinav.test.human")
    log.debug("hidden at info")
    log.warning("INS %d silent", 2)
    assert re.fullmatch(
        r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3} WARNING trinav\.test\.human: INS 2 silent\n", stream.getvalue()
    )


def test_journal_detected_by_journal_stream_of_stderr(tmp_path: Path) -> None:
    with (tmp_path / "stderr").open("w") as stream:
        st = os.fstat(stream.fileno())
        assert journal_attached(stream, {"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"})
        assert not journal_attached(stream, {"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino + 1}"})
        assert not journal_attached(stream, {"INVOCATION_ID": "0123456789abcdef"})
        assert not journal_attached(stream, {})
    assert not journal_attached(io.StringIO(), {"JOURNAL_STREAM": "1:2"})


def test_setup_logging_detects_journal_from_env(
    root_logger: logging.Logger, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    with (tmp_path / "stderr").open("w") as stream:
        st = os.fstat(stream.fileno())
        monkeypatch.setenv("JOURNAL_STREAM", f"{st.st_dev}:{st.st_ino}")
        setup_logging("info", stream=stream)
        logging.getLogger("trinav.test.detect").info("up")
    assert (tmp_path / "stderr").read_text() == "<6>trinav.test.detect: up\n"


def test_setup_logging_twice_replaces_its_handler(root_logger: logging.Logger) -> None:
    setup_logging("info", force_journal=False, stream=io.StringIO())
    second = setup_logging("DEBUG", force_journal=True, stream=io.StringIO())
    assert [h for h in root_logger.handlers if h.get_name() == HANDLER_NAME] == [second]
    assert root_logger.level == logging.DEBUG
    assert any(isinstance(f, RateLimitFilter) for f in second.filters)


def test_setup_logging_rejects_unknown_level(root_logger: logging.Logger) -> None:
    with pytest.raises(ValueError, match="verbose"):
        setup_logging("verbose")
