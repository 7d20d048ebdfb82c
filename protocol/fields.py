"""How a wire field is declared: its type, its rule, its unit and its meaning, in one place.

Every message type (:mod:`platoon.protocol.messages`, :mod:`platoon.protocol.wire`) is a
frozen ``msgspec.Struct`` whose fields are annotated ``Annotated[T, Wire(...)]``. That
declaration is the only one: the decoder's checks, the encoder's field order, the JSON
Schemas and CSV columns of ``platoon export``, and the field tables of ``docs/protocol.md``
are all derived from it (:func:`wire_fields`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Annotated, Any, Final, get_args, get_origin, get_type_hints

__all__ = [
    "HEADER",
    "INT_MAX",
    "FieldSpec",
    "Wire",
    "wire_fields",
]

#: Integers on the wire are in ``[0, 2^63)`` unless a field says otherwise.
INT_MAX: Final[int] = (1 << 63) - 1

#: The kinds of field, and what the decoder accepts for each.
KINDS: Final[frozenset[str]] = frozenset(
    {
        "const",  # the header's schema, type and run: a fixed value
        "int",  # an integer in [minimum, maximum]
        "number",  # a finite double (an integer is accepted and converted)
        "str",  # a string of at most `limit` characters
        "bool",
        "vec",  # a list of len(parts) numbers
        "matrix",  # shape[0] lists of shape[1] numbers
        "json-map",  # a map of JSON data (string keys, nesting bounded)
    }
)


@dataclass(frozen=True, slots=True)
class Wire:
    """What a field is on the wire; the metadata of its ``Annotated`` type.

    Attributes
    ----------
    kind : str
        One of :data:`KINDS`.
    unit : str
        Its unit (``"m/s"``), empty if none.
    doc : str
        What it means (one sentence, as docs/protocol.md shows it).
    limit : int or None
        ``str``: the longest accepted, in characters.
    parts : tuple of str
        ``vec``: the names of the components (the CSV columns ``<name>_<part>``).
    shape : tuple of int
        ``matrix``: rows and columns.
    minimum, maximum : int
        ``int``: the accepted range (``maximum`` None: ``2^63 − 1``). A ``minimum`` below 0
        admits exactly that one negative value (``age = −1`` while braking).
    choices : tuple
        The only accepted values (``int`` and ``str``), if not empty.
    optional : bool
        May be absent (logs written before it existed); the struct's default is used then.
    key_robot : bool
        ``str``: must equal the key's robot when the decoder is given one.
    """

    kind: str
    unit: str = ""
    doc: str = ""
    limit: int | None = None
    parts: tuple[str, ...] = ()
    shape: tuple[int, int] = (0, 0)
    minimum: int = 0
    maximum: int | None = None
    choices: tuple[Any, ...] = ()
    optional: bool = False
    key_robot: bool = False

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"unknown wire field kind {self.kind!r}")


@dataclass(frozen=True, slots=True)
class FieldSpec:
    """One field of a message type, as derived from its declaration."""

    name: str
    wire: Wire
    nullable: bool
    default: Any = None

    @property
    def kind(self) -> str:
        return self.wire.kind


#: The header every message starts with: the schema version, the type, the run id, the
#: per-publisher sequence number and the tick (docs/protocol.md, "The header").
HEADER: Final[tuple[FieldSpec, ...]] = (
    FieldSpec("schema", Wire("const", doc="wire schema version"), False),
    FieldSpec("type", Wire("const", doc="message type"), False),
    FieldSpec("run", Wire("const", doc="run id (the key's run)"), False),
    FieldSpec("seq", Wire("int", doc="per-publisher sequence number, from 0 on each key"), False),
    FieldSpec("k", Wire("int", unit="tick", doc="tick; sim time is k·dt"), False),
)


@functools.cache
def wire_fields(cls: type) -> tuple[FieldSpec, ...]:
    """The fields of ``cls`` annotated with :class:`Wire`, in declaration order."""
    hints = get_type_hints(cls, include_extras=True)
    defaults = dict(zip(cls.__struct_fields__[::-1], cls.__struct_defaults__[::-1], strict=False))
    out = []
    for name in cls.__struct_fields__:
        hint = hints[name]
        if get_origin(hint) is not Annotated:
            continue
        base, *meta = get_args(hint)
        wire = next((m for m in meta if isinstance(m, Wire)), None)
        if wire is None:
            continue
        nullable = type(None) in get_args(base)
        out.append(FieldSpec(name, wire, nullable, defaults.get(name)))
    return tuple(out)
