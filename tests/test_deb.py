"""The Debian package: the man pages document what the code has, `make deb` builds the package,
and installed it gives the command, the unit, the conffile and the man pages; purged it leaves
nothing behind.

The install runs on this machine seen through a copy-on-write layer: an overlay over / in a
private mount namespace, chrooted into.  dpkg, the maintainer scripts and the checks run against
the real system (its python3, systemd-analyze, man-db, dpkg database), but every write lands in
the test's own upper directory.  So the machine's dpkg lock is never taken and its database never
changed, /opt/trinav never appears under a suite running beside this one (test_systemd.py looks
for it), two copies of this test do not meet, and the upper directory, read after the purge, is
the exact list of what install, use and purge left behind.
"""

from __future__ import annotations

import itertools
import os
import re
import shlex
import shutil
import subprocess
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import ClassVar

import pytest

from trinav import __version__, config
from trinav.cli import build_parser

REPO = Path(__file__).resolve().parents[1]
MAN1 = REPO / "docs" / "man" / "trinav.1"
MAN5 = REPO / "docs" / "man" / "trinav.toml.5"
MAX_EXPOSURE = 2.0  # as tests/test_systemd.py holds the checkout's unit to


# --- the man pages against the code ------------------------------------------------------------
def _sections(path: Path) -> dict[str, list[str]]:
    """Roff source split at .SH/.SS headings: heading → its lines, roff's \\- read as -."""
    sections: dict[str, list[str]] = {"": []}
    current = ""
    for raw in path.read_text().splitlines():
        line = raw.replace("\\-", "-")
        if line.startswith((".SH ", ".SS ")):
            current = line[4:].strip().strip('"')
            sections[current] = []
        else:
            sections[current].append(line)
    return sections


def _documented_keys(lines: list[str]) -> set[str]:
    """The keys an item list names: `.BR key ", " key " (type, default …)"` after each .TP."""
    keys: set[str] = set()
    for previous, line in itertools.pairwise(lines):
        if previous == ".TP" and line.startswith(".BR "):
            keys |= {t for t in shlex.split(line)[1:] if re.fullmatch(r"[a-z][a-z0-9_]*", t)}
    return keys


def test_trinav_1_documents_every_command_and_option() -> None:
    sections = _sections(MAN1)
    parser = build_parser()
    everywhere = {s for a in parser._actions for s in a.option_strings}  # in OPTIONS, once
    (commands,) = (a for a in parser._actions if a.dest == "command")
    assert commands.choices is not None
    for name, sub in commands.choices.items():
        heading = next((h for h in sections if h.split(" ")[0] == name), None)
        assert heading is not None, f"trinav.1 has no subsection for `trinav {name}`"
        text = "\n".join(sections[heading])
        for action in sub._actions:
            if not action.option_strings or set(action.option_strings) <= everywhere:
                continue  # positionals are in the heading's synopsis; --help, --log-level in OPTIONS
            spellings = action.option_strings
            assert any(s in text for s in spellings), f"trinav {name}: {spellings}"
    options = "\n".join(sections["OPTIONS"])
    for action in parser._actions:
        if action.option_strings:
            assert any(s in options for s in action.option_strings), action.option_strings


SCHEMA_SECTIONS = {
    "[sampling]": config.SAMPLING,
    "[estimator]": config.ESTIMATOR,
    "[emitter]": config.EMITTER,
    "[state]": config.STATE,
    "[fusion]": config.FUSION,
    "[integrity]": config.INTEGRITY,
    "[alerts]": config.ALERTS,
    "Keys of every INS": config.INS_COMMON,
    "Keys of every output": config.OUTPUT_COMMON,
}


def test_trinav_toml_5_documents_every_key_where_it_belongs() -> None:
    """Both ways: each key of the loader's schema in its section, no section naming a stale key.
    The per-driver keys are under `driver = "…"`, once for [[ins]] and once for [[output]]."""
    sections = _sections(MAN5)
    for heading, schema in SCHEMA_SECTIONS.items():
        assert _documented_keys(sections[heading]) == set(schema), heading
    headings = list(sections)
    for table, per_driver in (("[[ins]]", config.INS_BY_DRIVER), ("[[output]]", config.OUTPUT_BY_DRIVER)):
        start = headings.index(table)
        part = headings[start + 1 :]
        for driver, schema in per_driver.items():
            heading = next(h for h in part if h == f"driver = \\(dq{driver}\\(dq")
            assert _documented_keys(sections[heading]) == set(schema), (table, driver)


def test_the_example_in_trinav_toml_5_is_a_valid_configuration() -> None:
    lines = _sections(MAN5)["EXAMPLE"]
    body = lines[lines.index(".nf") + 1 : lines.index(".fi")]
    loaded = config.parse(tomllib.loads("\n".join(body)), "trinav.toml(5) EXAMPLE")
    assert [e.driver for e in loaded.ins] == ["nmea0183", "nmea0183", "nmea2000"]


@pytest.mark.skipif(shutil.which("man") is None, reason="man is not installed (package man-db)")
@pytest.mark.parametrize("page", [MAN1, MAN5], ids=lambda p: p.name)
def test_man_page_renders_without_warnings(page: Path) -> None:
    env = {**os.environ, "LC_ALL": "C.UTF-8", "MANWIDTH": "80", "MAN_KEEP_FORMATTING": ""}
    result = subprocess.run(
        ["man", "--warnings", "-l", str(page)], capture_output=True, text=True, env=env, timeout=60
    )
    assert (result.returncode, result.stderr) == (0, "")
    assert "SEE ALSO" in result.stdout


# --- the package, built and installed --------------------------------------------------------------
BUILD_TOOLS = ("dpkg-buildpackage", "dh", "dh_virtualenv", "git", "make")
SANDBOX_TOOLS = ("unshare", "mount", "chroot", "systemd-analyze", "man", "dpkg")

# What dpkg and the triggers it runs keep by design after a purge: its database and log,
# debconf's cache, man-db's index, deb-systemd-helper's state directories.
KEPT_BY_DESIGN = (
    "var/lib/dpkg/",
    "var/log/",
    "var/cache/debconf/",
    "var/cache/man/",
    "var/lib/systemd/deb-systemd-helper-enabled/",
    "var/lib/systemd/deb-systemd-helper-masked/",
)

_MOUNT_AND_CHROOT = r"""
set -e
upper=$1 work=$2 root=$3 share=$4
shift 4
mount -t overlay overlay -o "lowerdir=/,upperdir=$upper,workdir=$work" "$root"
for fs in dev proc sys; do mount --rbind "/$fs" "$root/$fs"; done
# A fresh /run (no /run/systemd/system: no systemd to talk to, as on this machine) and /tmp,
# which also hides the test's own directories from the overlay.
mount -t tmpfs tmpfs "$root/run"
mount -t tmpfs tmpfs "$root/tmp"
mkdir "$root/tmp/share"
mount --bind "$share" "$root/tmp/share"
exec chroot "$root" "$@"
"""


class Sandbox:
    """This machine through an overlay: reads see /, writes go to ``upper``.  Each run() mounts
    it afresh in a new mount namespace, so nothing is mounted between calls or after the test."""

    ENV: ClassVar[dict[str, str]] = {
        "PATH": "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin",
        "HOME": "/root",
        "LC_ALL": "C.UTF-8",
        "DEBIAN_FRONTEND": "noninteractive",
        "SYSTEMD_PAGER": "",
        "SYSTEMD_COLORS": "0",
    }

    def __init__(self, base: Path, share: Path) -> None:
        self.upper, self.work, self.root = base / "upper", base / "work", base / "root"
        for d in (self.upper, self.work, self.root):
            d.mkdir()
        self.share = share

    def run(self, *argv: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
        dirs = (self.upper, self.work, self.root, self.share)
        return subprocess.run(
            ["unshare", "--mount", "--propagation", "private", "sh", "-c", _MOUNT_AND_CHROOT, "sandbox"]
            + [str(d) for d in dirs]
            + list(argv),
            capture_output=True,
            text=True,
            timeout=timeout,
            env=self.ENV,
            check=False,
        )

    def exists(self, path: str) -> bool:
        return self.run("sh", "-c", 'test -e "$1" || test -L "$1"', "exists", path).returncode == 0

    def left_behind(self) -> list[str]:
        """Entries of the upper layer that are not copied-up directories of the machine nor
        kept by dpkg by design: what install, use and purge left behind."""
        found = []
        for dirpath, dirnames, filenames in os.walk(self.upper):
            for name in dirnames + filenames:
                entry = Path(dirpath, name)
                rel = entry.relative_to(self.upper).as_posix()
                lower = Path("/", rel)
                is_dir = entry.is_dir() and not entry.is_symlink()
                if is_dir and lower.is_dir() and not lower.is_symlink():
                    continue  # a directory of the machine, copied up for a change inside it
                if not (rel + ("/" if is_dir else "")).startswith(KEPT_BY_DESIGN):
                    found.append(rel)
        return sorted(found)


def _skip_unless_package_tools() -> None:
    if not hasattr(os, "geteuid") or os.geteuid() != 0:
        pytest.skip("building and installing a .deb needs root (dpkg, mount namespaces)")
    missing = [t for t in BUILD_TOOLS + SANDBOX_TOOLS if shutil.which(t) is None]
    if missing:
        pytest.skip(f"not installed: {', '.join(missing)} (apt-get install debhelper dh-virtualenv; .ci/run)")
    if not (REPO / ".git").exists():
        pytest.skip("make deb copies the files git knows: not a git checkout")
    probe = subprocess.run(["unshare", "--mount", "true"], capture_output=True, text=True, check=False)
    if probe.returncode != 0:
        pytest.skip(f"no mount namespace for the install sandbox: {probe.stderr.strip()}")


@pytest.fixture(scope="module")
def deb(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """`make deb` from the checkout into a directory of the test's; the build tree removed."""
    _skip_unless_package_tools()
    out = tmp_path_factory.mktemp("deb")
    build = out / "build"
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH", "PYTHONHOME")}
    log = out / "build.log"
    with log.open("w") as fh:
        result = subprocess.run(
            ["make", "--no-print-directory", "deb", f"DEB_BUILD={build}", f"DEB_OUT={out}"],
            cwd=REPO,
            stdout=fh,
            stderr=subprocess.STDOUT,
            env=env,
            timeout=1500,
            check=False,
        )
    assert result.returncode == 0, log.read_text()[-6000:]
    shutil.rmtree(build)
    (package,) = out.glob("trinav_*.deb")
    yield package


def _dpkg_field(package: Path, field: str) -> str:
    return subprocess.run(
        ["dpkg-deb", "--field", str(package), field], capture_output=True, text=True, check=True
    ).stdout.strip()


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_package_installs_works_and_purges_without_a_trace(deb: Path, tmp_path: Path) -> None:
    """Build (~4 min on a loaded two-core machine), install, use, remove, purge (~1 min)."""
    assert _dpkg_field(deb, "Package") == "trinav"
    assert _dpkg_field(deb, "Version") == __version__
    box = Sandbox(tmp_path, deb.parent)

    installed = box.run("dpkg", "-i", f"/tmp/share/{deb.name}")
    assert installed.returncode == 0, installed.stdout + installed.stderr
    files = box.run("dpkg-query", "-L", "trinav").stdout.split("\n")

    assert box.run("sh", "-c", "command -v trinav").stdout == "/usr/bin/trinav\n"
    version = box.run("trinav", "--version")
    assert (version.returncode, version.stdout) == (0, f"trinav {__version__}\n"), version.stderr

    example = config.load(REPO / "config" / "trinav.toml")
    checked = box.run("trinav", "check-config", "/etc/trinav/trinav.toml")
    expected = f"/etc/trinav/trinav.toml: OK ({len(example.ins)} INS, {len(example.outputs)} outputs)\n"
    assert (checked.returncode, checked.stdout) == (0, expected), checked.stderr

    # the conffile is the example, readable by the service's transient user
    conffiles = box.run("dpkg-query", "-W", "-f=${Conffiles}", "trinav").stdout
    assert re.search(r"^ /etc/trinav/trinav\.toml [0-9a-f]{32}$", conffiles, re.M), conffiles
    conf = "/etc/trinav/trinav.toml"
    assert box.run("cat", conf).stdout == (REPO / "config" / "trinav.toml").read_text()
    assert box.run("stat", "-c", "%a", conf).stdout == "644\n"

    # the unit, as in the checkout, where bookworm's debhelper puts units; not enabled
    (unit,) = [f for f in files if re.fullmatch(r"(/usr)?/lib/systemd/system/trinav\.service", f)]
    assert box.run("cat", unit).stdout == (REPO / "systemd" / "trinav.service").read_text()
    wants = list((box.upper / "etc" / "systemd").rglob("trinav.service"))
    assert wants == [], "installing enabled the unit"
    verified = box.run("systemd-analyze", "verify", unit)
    assert (verified.returncode, verified.stdout + verified.stderr) == (0, "")
    security = box.run("systemd-analyze", "security", "--offline=true", "--no-pager", unit)
    match = re.search(r"Overall exposure level for trinav\.service: (\d+\.\d+)", security.stdout)
    assert match is not None, security.stdout + security.stderr
    assert float(match[1]) <= MAX_EXPOSURE, security.stdout

    for page, section in (("trinav", "1"), ("trinav.toml", "5")):
        where = box.run("man", "-w", section, page)
        assert where.returncode == 0, where.stderr
        assert where.stdout.strip() == f"/usr/share/man/man{section}/{page}.{section}.gz"

    # nothing written at run time beside what dpkg knows (bytecode, caches)
    venv = box.upper / "opt" / "trinav"
    on_disk = {"/" + p.relative_to(box.upper).as_posix() for p in venv.rglob("*")}
    assert on_disk - set(files) == set()

    # the service's state as systemd lays it out for DynamicUser=yes, then remove: kept
    private_existed = box.exists("/var/lib/private")
    made = box.run(
        "sh",
        "-ec",
        "mkdir -p /var/lib/private/trinav; : > /var/lib/private/trinav/trinav.sqlite;"
        " ln -s private/trinav /var/lib/trinav",
    )
    assert made.returncode == 0, made.stderr
    removed = box.run("dpkg", "--remove", "trinav")
    assert removed.returncode == 0, removed.stdout + removed.stderr
    assert not box.exists("/usr/bin/trinav")
    assert not box.exists("/opt/trinav")
    assert box.exists("/etc/trinav/trinav.toml")
    assert box.exists("/var/lib/trinav/trinav.sqlite")

    purged = box.run("dpkg", "--purge", "trinav")
    assert purged.returncode == 0, purged.stdout + purged.stderr
    status = box.run("dpkg-query", "-W", "-f=${db:Status-Status}", "trinav")
    assert status.stdout in ("", "not-installed"), status.stdout
    for path in ("/etc/trinav", "/var/lib/trinav", "/var/lib/private/trinav", unit):
        assert not box.exists(path), path
    # an empty /var/lib/private stays, as systemd leaves it for every DynamicUser service
    assert box.left_behind() == ([] if private_existed else ["var/lib/private"])
