"""One DBC message compiled once into shift-and-mask integer arithmetic (pure: the fast codec).

The CAN codec is the hot path of every vehicle step; cantools' general encode/decode stays the
reference (``tests/unit/test_canframes_compiled.py``) and the fallback for other layouts.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from cantools.database import Message
from cantools.database.conversion import IdentityConversion, LinearConversion, LinearIntegerConversion


class CompiledLayout:
    """One DBC message compiled once into shift-and-mask integer arithmetic.

    For messages whose signals are all little-endian integers (every message of vehicle.dbc),
    encode/decode give exactly what cantools' ``Message.encode(strict=False)`` /
    ``Message.decode(decode_choices=False)`` give (it uses the signals' own cantools conversion
    objects; tested against cantools on random values), at a fraction of the cost: the codec is
    the hot path of every vehicle step. ``compile`` returns None for any other layout (big-endian,
    float or multiplexed signals), and the caller then uses cantools itself.
    """

    __slots__ = ("_fields", "decode", "encode", "length", "roundtrip")

    def __init__(self, fields: tuple[tuple[str, int, int, int, bool, Any], ...], length: int) -> None:
        # fields: (name, start bit, length, mask, signed, cantools conversion) per signal
        self.length = length
        self._fields = fields
        # the codec of this one layout, written out and compiled once (as dataclasses writes its
        # methods): the arithmetic of the loop over signals, without the loop, the lookups and
        # the conversion-kind tests per call
        self.encode: Callable[[dict[str, Any]], bytes] = _generate(_encode_source(fields, length), fields,
                                                                   "encode")
        self.decode: Callable[[bytes | bytearray], dict[str, Any]] = _generate(_decode_source(fields), fields,
                                                                               "decode")
        # decode(encode(values)) without the bytes: what a receiver of the frame reads (the same
        # arithmetic and the same ValueError; raw & mask then sign-extension gives back raw)
        self.roundtrip: Callable[[dict[str, Any]], dict[str, Any]] = _generate(
            _roundtrip_source(fields), fields, "roundtrip")

    @property
    def fields(self) -> tuple[tuple[str, int, int, int, bool, Any], ...]:
        """(name, start bit, length, mask, signed, cantools conversion) per signal."""
        return self._fields

    def quantiser(self, name: str) -> Callable[[Any], Any]:
        """``roundtrip`` of one signal: its value in, what a decoder reads out (ValueError where
        ``encode`` raises one for it)."""
        for i, (sig, _, n_bits, mask, signed, conv) in enumerate(self._fields):
            if sig == name:
                lines = ["def quantise(v):", *_raw_lines(i, sig, n_bits, mask, signed, conv, "v"),
                         f"    return {_scaled_value(i, conv, 'raw')}"]
                return _generate("\n".join(lines), self._fields, "quantise")
        raise KeyError(name)

    @staticmethod
    def compile(msg: Message) -> CompiledLayout | None:
        """The layout of ``msg``, compiled once per message object (every OBU of a process opens a
        sender and a checker over the same cached DBC; compiling is ~0.5 ms a message)."""
        hit = _COMPILED.get(id(msg))
        if hit is not None and hit[0] is msg:
            return hit[1]
        layout = CompiledLayout._compile(msg)
        _COMPILED[id(msg)] = (msg, layout)  # the message is kept, so its id is never reused
        return layout

    @staticmethod
    def _compile(msg: Message) -> CompiledLayout | None:
        if msg.is_multiplexed() or msg.is_container:
            return None
        fields = []
        for sig in msg.signals:
            if sig.byte_order != "little_endian" or sig.is_float or sig.multiplexer_ids:
                return None
            fields.append((sig.name, sig.start, sig.length, (1 << sig.length) - 1, sig.is_signed,
                           sig.conversion))
        return CompiledLayout(tuple(fields), msg.length)


_COMPILED: dict[int, tuple[Message, CompiledLayout | None]] = {}


def _encode_source(fields: tuple[tuple[str, int, int, int, bool, Any], ...], length: int) -> str:
    lines = ["def encode(values):", "    word = 0"]
    for i, (name, start, n_bits, mask, signed, conv) in enumerate(fields):
        lines += _raw_lines(i, name, n_bits, mask, signed, conv)
        lines.append(f"    word |= (raw & {mask}) << {start}")
    lines.append(f"    return word.to_bytes({length}, 'little')")
    return "\n".join(lines)


def _raw_lines(i: int, name: str, n_bits: int, mask: int, signed: bool, conv: Any,
               value: str = "") -> list[str]:
    """The encoder's raw value of one signal (``value``: the expression of its value; default
    ``values[name]``), checked to fit its bits (as ``raw``)."""
    kind = type(conv)
    value = value or f"values[{name!r}]"
    if kind is IdentityConversion and not conv.is_float:  # cantools' own arithmetic, inlined
        lines = [f"    raw = round({value})"]
    elif kind is LinearConversion and not conv.is_float:
        lines = [f"    raw = round(({value} - offset_{i}) / scale_{i})"]
    else:  # (LinearIntegerConversion divides exactly where it can: its own method)
        lines = [f"    raw = conversion_{i}.numeric_scaled_to_raw({value})"]
    lo, hi = (-(1 << (n_bits - 1)), (1 << (n_bits - 1)) - 1) if signed else (0, mask)
    fits = f"does not fit in {n_bits} bits"
    return [*lines, f"    if not {lo} <= raw <= {hi}:",  # (the signal name: from the namespace)
            f"        raise ValueError(f'{{name_{i}}}: raw value {{raw}} {fits}')"]


def _scaled(i: int, name: str, conv: Any, raw: str) -> str:
    """The decoder's value of signal ``i`` from its raw value, as a dict item."""
    return f"{name!r}: {_scaled_value(i, conv, raw)}"


def _scaled_value(i: int, conv: Any, raw: str) -> str:
    kind = type(conv)
    if kind is IdentityConversion:
        return raw
    if kind is LinearConversion or kind is LinearIntegerConversion:
        return f"{raw} * scale_{i} + offset_{i}"
    return f"conversion_{i}.raw_to_scaled({raw}, False)"


def _roundtrip_source(fields: tuple[tuple[str, int, int, int, bool, Any], ...]) -> str:
    lines = ["def roundtrip(values):"]
    for i, (name, _, n_bits, mask, signed, conv) in enumerate(fields):
        lines += _raw_lines(i, name, n_bits, mask, signed, conv)
        lines.append(f"    raw_{i} = raw")
    lines.append(_return_dict(fields))
    return "\n".join(lines)


def _return_dict(fields: tuple[tuple[str, int, int, int, bool, Any], ...]) -> str:
    return "    return {" + ", ".join(_scaled(i, f[0], f[5], f"raw_{i}") for i, f in enumerate(fields)) + "}"


def _decode_source(fields: tuple[tuple[str, int, int, int, bool, Any], ...]) -> str:
    lines = ["def decode(data):", "    word = int.from_bytes(data, 'little')"]
    for i, (_, start, n_bits, mask, signed, _) in enumerate(fields):
        lines.append(f"    raw_{i} = (word >> {start}) & {mask}")
        if signed:
            lines += [f"    if raw_{i} >> {n_bits - 1}:", f"        raw_{i} -= {1 << n_bits}"]
    lines.append(_return_dict(fields))
    return "\n".join(lines)


def _generate(source: str, fields: tuple[tuple[str, int, int, int, bool, Any], ...], name: str) -> Any:
    namespace: dict[str, Any] = {}
    for i, (*_, conv) in enumerate(fields):  # floats and objects by reference, never by repr
        namespace[f"conversion_{i}"] = conv
        namespace[f"name_{i}"] = fields[i][0]
        namespace[f"scale_{i}"] = getattr(conv, "scale", 1)
        namespace[f"offset_{i}"] = getattr(conv, "offset", 0)
    exec(compile(source, f"<compiled CAN layout {name}>", "exec"), namespace)
    return namespace[name]
