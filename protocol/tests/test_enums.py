"""Every enum on the host link, in Python, against the schema the Rust types write
(protocol/vectors/enums.json, from protocol/src/schema.rs): the same names, the same variants,
in the same order, so that reordering, renaming, adding or removing a variant on either side
fails here."""

import enum
import json
import pathlib

from critter_protocol import messages
from critter_protocol.postcard import UnionType

SCHEMA = json.loads(
    (pathlib.Path(__file__).resolve().parents[1] / "vectors" / "enums.json").read_text()
)


def python_enums() -> dict[str, list[str]]:
    """The wire enums of critter_protocol.messages: IntEnums (enums without data) and the
    union types (enums with data), each with its variants in wire order."""
    out: dict[str, list[str]] = {}
    for value in vars(messages).values():
        if (
            isinstance(value, type)
            and issubclass(value, enum.IntEnum)
            and not issubclass(value, enum.IntFlag)
            and value.__module__ == messages.__name__
        ):
            members = sorted(value, key=int)
            # The value of a member is its variant index on the wire.
            assert [int(m) for m in members] == list(range(len(members))), value
            out[value.__name__] = [m.name for m in members]
        elif isinstance(value, UnionType):
            out[value.name] = [v.name for v in value.variants]
    return out


def test_the_python_enums_are_the_rust_enums_variant_for_variant():
    assert SCHEMA["protocol_version"] == messages_protocol_version()
    python = python_enums()
    assert sorted(python) == sorted(SCHEMA["enums"]), "an enum is missing on one side"
    for name, variants in SCHEMA["enums"].items():
        assert python[name] == variants, f"{name}: Python {python[name]} != Rust {variants}"


def test_the_fault_bits_are_the_rust_fault_bits():
    assert {f.name: int(f) for f in messages.Fault} == SCHEMA["fault_bits"]


def test_a_reordered_variant_would_be_caught():
    # The check compares order, not only membership: swapping two NackReason variants in
    # Python gives a list the schema does not equal.
    rust = SCHEMA["enums"]["NackReason"]
    swapped = [rust[1], rust[0], *rust[2:]]
    assert sorted(swapped) == sorted(rust) and swapped != rust
    assert python_enums()["NackReason"] != swapped


def messages_protocol_version() -> int:
    from critter_protocol.link import PROTOCOL_VERSION

    return PROTOCOL_VERSION
