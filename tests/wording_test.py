"""The project speaks of itself, not of how it was made: no tracked text file refers to issue
numbers, work items, or rounds and sessions of development work. Technical uses stay allowed:
a Zenoh session, a session token, a round trip, ``round()``."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

TEXT_SUFFIXES = {".py", ".md", ".toml", ".json5", ".json", ".txt", ".cfg", ".ini", ".yml",
                 ".yaml", ".dbc", ".sh", ".rst"}
TEXT_NAMES = {"run", "Makefile", ".gitignore"}

_ROUND_WORDS = ("this|last|previous|earlier|later|next|that|each|one|a|the|first|second|third|"
                "fourth|final|review|another|same")
PATTERNS: tuple[tuple[str, re.Pattern[str]], ...] = (
    ("an issue number", re.compile(r"\bissues?\s*#?\d+", re.I)),
    ("an issue number", re.compile(r"(?<![\w&/#])#\d{1,4}\b")),
    ("a work item", re.compile(r"\bitems?\s+\d+\b", re.I)),
    ("a goal of a work item", re.compile(r"\bgoals?\s+\d+\b", re.I)),
    ("a round of development", re.compile(
        rf"\b({_ROUND_WORDS})\s+rounds?\b(?![-_ ]?trips?)", re.I)),
    ("a round of development", re.compile(r"\brounds?\s+(\d+|of\s+(issue|review|work|"
                                          r"development|changes|fixes))\b", re.I)),
    ("a session of development work", re.compile(
        r"\b(this|last|earlier|later|previous|next|development|work|working|coding)\s+"
        r"sessions?\b|\bsessions?\s+\d+\b", re.I)),
)
TECHNICAL_SESSION = re.compile(r"zenoh|token|session\.|_session|session\(|`session`", re.I)
"""A line that speaks of a session in the technical sense (a Zenoh session and its token)."""

OTHERS = ("apac/", "bus/", "joint_agent/", "plant_sim/", "contract/", "tests/")
"""The code packages and the system tests, checked by the second test."""


def _tracked() -> list[str]:
    try:
        out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True,
                             timeout=30, check=True).stdout
    except (OSError, subprocess.SubprocessError):
        pytest.skip("not a git checkout: no list of tracked files")
    return [f for f in out.splitlines()
            if Path(f).suffix in TEXT_SUFFIXES or Path(f).name in TEXT_NAMES]


def references(line: str) -> list[str]:
    """What ``line`` says of the development work, one phrase per kind found."""
    found = []
    for what, pattern in PATTERNS:
        m = pattern.search(line)
        if m and not (what.startswith("a session") and TECHNICAL_SESSION.search(line)):
            found.append(f"{what}: {m.group(0)!r}")
    return found


def _hits(files: list[str]) -> list[str]:
    hits = []
    for f in files:
        if f == "tests/wording_test.py":
            continue
        try:
            text = (ROOT / f).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError):
            continue
        for n, line in enumerate(text.splitlines(), 1):
            hits += [f"{f}:{n}: {r}" for r in references(line)]
    return hits


# the phrases the patterns must find, assembled here so that this file does not say them
_FOUND = [(" ".join(words)) for words in (
    ("before", "issue", "14's last", "round"), ("issue", "#" + "3"),
    ("Goal", "1 of", "issue", "14 asks"),
    ("in a", "later", "session"), ("This", "round", "took two steps"), ("earlier", "rounds"),
    ("see", "item", "8 of the review"), ("in", "this", "session"))]


@pytest.mark.parametrize("line", _FOUND)
def test_the_patterns_find_references_to_the_development_work(line):
    assert references(line), line


@pytest.mark.parametrize("line", [
    "the Zenoh session of the plant", "each agent's session token", "a round trip",
    "the raw round-trip time", "int(round(t * 1e9))", "one Zenoh session per process",
    "this Zenoh session", "A session without valid credentials cannot open a link",
    "round trips", 'solid_capstyle="round"', "color #ffffff",
])
def test_technical_uses_are_allowed(line):
    assert not references(line), references(line)


def test_documents_configs_and_benchmarks_do_not_speak_of_the_development_work():
    files = [f for f in _tracked() if not f.startswith(OTHERS)]
    hits = _hits(files)
    assert not hits, "\n".join(hits)


def test_code_and_tests_do_not_speak_of_the_development_work():
    files = [f for f in _tracked() if f.startswith(OTHERS)]
    hits = _hits(files)
    assert not hits, "\n".join(hits)
