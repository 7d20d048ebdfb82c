"""docs/protocol.md's field tables are the message declarations, rendered."""

from __future__ import annotations

import re
from pathlib import Path

from platoon.protocol import wire
from platoon.tools.log.export import markdown_table

DOC = Path(__file__).resolve().parent.parent / "docs" / "protocol.md"
BLOCK = re.compile(r"^<!-- fields: ([a-z_]+) -->\n(.*?)\n<!-- /fields -->$", re.M | re.S)


def test_every_message_type_has_its_table() -> None:
    kinds = [m.group(1) for m in BLOCK.finditer(DOC.read_text())]
    assert sorted(kinds) == sorted(["header", *wire.MESSAGE_TYPES])
    assert len(set(kinds)) == len(kinds)


def test_each_table_is_its_declaration() -> None:
    for m in BLOCK.finditer(DOC.read_text()):
        kind, table = m.group(1), m.group(2)
        assert table == markdown_table(kind), f"docs/protocol.md table of {kind!r} is stale"


def test_a_changed_declaration_changes_its_table() -> None:
    # The comparison above is not vacuous: every declared field is a row of its table.
    for kind, cls in wire.MESSAGE_TYPES.items():
        table = markdown_table(kind)
        body = wire.message_fields(cls)[5:]
        assert [f"| `{f.name}` |" in table for f in body] == [True] * len(body), kind
