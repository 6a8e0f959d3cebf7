"""The wire layout stays in the protocol package: outside ``bench/protocol`` no code splits an id by hand
(``>> 4``, ``& 0xF``, ``<< 4``), reads the alive-counter nibble, bounds an id by ``0x7FF`` or writes the
TauD/TauM frame limits (32.767 / 32.768) as literals; it asks :mod:`bench.protocol.layout` and the
codec (``split_id``, ``make_id``, ``MessageSpec.alive_counter``, ``signal_range``, ``symmetric_limit``).

Code only: comments and strings may name the numbers."""

from __future__ import annotations

import io
import tokenize
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: still to move this round by their owners (engineer C: the batch and the plant core); an entry that no
#: longer holds a hand-written layout fails the test, so the list only shrinks
PENDING: set[str] = set()  # bench/sim/batch.py and plant_emulator/core.py: clean since issue-8-params

_SHIFT_MASK = {(">>", "4"), ("<<", "4"), ("&", "0xF"), ("&", "0x0F"), ("&", "0xf"), ("&", "0x0f"), ("&", "15")}
_LITERALS = {"0x7FF", "0x7ff", "2047", "32.767", "32.768"}


def layout_literals(text: str) -> list[tuple[int, str]]:
    """``(line, what)`` of every hand-written wire-layout operation or limit in Python ``text``."""
    toks = [t for t in tokenize.generate_tokens(io.StringIO(text).readline)
            if t.type not in (tokenize.COMMENT, tokenize.NL, tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT)]
    out = []
    for a, b in zip(toks, toks[1:]):
        if a.type == tokenize.OP and b.type == tokenize.NUMBER and (a.string, b.string) in _SHIFT_MASK:
            out.append((a.start[0], f"{a.string} {b.string}"))
    out += [(t.start[0], t.string) for t in toks if t.type == tokenize.NUMBER and t.string in _LITERALS]
    return out


def _files() -> list[Path]:
    files = [p for pkg in ("bench", "plant_emulator", "benchmarks") for p in sorted((ROOT / pkg).rglob("*.py"))]
    return [p for p in files if not p.relative_to(ROOT).as_posix().startswith("bench/protocol/")]


def test_no_wire_layout_outside_the_protocol_package():
    found = {}
    for p in _files():
        rel = p.relative_to(ROOT).as_posix()
        hits = layout_literals(p.read_text())
        if hits and rel not in PENDING:
            found[rel] = hits
    assert found == {}


@pytest.mark.parametrize("rel", sorted(PENDING))
def test_pending_entries_are_not_stale(rel):
    path = ROOT / rel
    assert path.is_file() and layout_literals(path.read_text()), f"{rel} is clean now: remove it from PENDING"


@pytest.mark.parametrize("code, n", [
    ("cls, node = fid >> 4, fid & 0xF\n", 2),
    ("fid = (c << 4) | node\n", 1),
    ("counter = data[1] & 0x0F\n", 1),
    ("ok = 0 <= fid <= 0x7FF\n", 1),
    ("tau = min(tau, 32.767)\n", 1),
    ("# fid >> 4 in a comment, 32.767 too\nx = '0x7FF'\n", 0),
    ("cls, node = split_id(fid)\n", 0),
])
def test_the_rule_sees_a_hand_written_layout(code, n):
    assert len(layout_literals(code)) == n
