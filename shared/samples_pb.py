"""Protobuf encoding of :class:`~shared.messages.SampleBatch` for recordings (MCAP protobuf profile).

The bus carries sample batches as JSON; the recorder stores them in this binary form, so that
``walkweigh process`` reads a batch's samples straight into arrays (``np.frombuffer`` on the packed
fields) instead of parsing a hundred numbers of JSON per batch. It is plain protobuf, described
in the file itself: the schema (encoding ``protobuf``) is a serialised
``google.protobuf.FileDescriptorSet`` and its name the fully qualified message name, so the
official protobuf libraries, ``@mcap/support`` and Foxglove decode the messages without this
code. The message::

    syntax = "proto3";
    package walkweigh.v1;

    // walkweigh.SampleBatch/1 (shared/messages.py), field for field.
    message SampleBatch {
      int64 seq = 1;
      sfixed64 t_ns = 2;                   // ns since the epoch
      string scale = 3;
      double rate_hz = 4;
      repeated sfixed64 sample_t_ns = 5;   // packed: little-endian int64s
      repeated double force_kg = 6;        // packed: little-endian float64s; NaN = JSON null
      repeated fixed32 flags = 7;          // packed: little-endian uint32s; empty when none
      int64 first_index = 8;
    }

The encoder and decoder are written here with ``struct`` and numpy (no generated code, no
runtime dependency): fixed-width packed fields are what make decoding a copy-free
``np.frombuffer``, and ``t_ns`` is ``sfixed64`` too because a 19-digit varint costs more to
read in Python than 8 fixed bytes. The decoder accepts any valid encoding of the message (fields
in any order, repeated fields packed or not, unknown fields skipped), as protobuf requires.

``force_kg`` is ``None`` in the struct where JSON has ``null``; here it is NaN, and any
non-finite force (the bus cannot carry NaN or inf: JSON writes them as ``null``) decodes back
to ``None``, so a batch recorded in this form decodes to what its JSON would have decoded to.
"""

from __future__ import annotations

import math
import struct
from typing import NamedTuple

import numpy as np

from shared import messages as m

SCHEMA_ENCODING = "protobuf"
MESSAGE_ENCODING = "protobuf"
PACKAGE = "walkweigh.v1"
#: The MCAP schema name: the fully qualified protobuf message name.
SCHEMA_NAME = f"{PACKAGE}.SampleBatch"

_I64 = np.dtype("<i8")
_F64 = np.dtype("<f8")
_U32 = np.dtype("<u4")
_Q = struct.Struct("<q")
_D = struct.Struct("<d")
_MASK64 = (1 << 64) - 1

# wire types
_VARINT, _FIXED64, _LEN, _FIXED32 = 0, 1, 2, 5


class DecodeError(ValueError):
    """The bytes are not a valid protobuf SampleBatch."""


class SampleFields(NamedTuple):
    """A decoded batch before any Python list is built (:func:`decode_fields`).

    ``sample_t_ns`` (int64), ``force_kg`` (float64, NaN for an invalid sample) and ``flags``
    (uint32, empty when none) are read-only little-endian arrays over the message bytes.
    """

    seq: int
    t_ns: int
    scale: str
    rate_hz: float
    sample_t_ns: np.ndarray
    force_kg: np.ndarray
    flags: np.ndarray
    first_index: int


def _varint(v: int) -> bytes:
    if v < 0x80:
        return bytes((v,))
    out = bytearray()
    while v >= 0x80:
        out.append((v & 0x7F) | 0x80)
        v >>= 7
    out.append(v)
    return bytes(out)


def _int64(v: int) -> bytes:
    if not -(1 << 63) <= v < (1 << 63):
        raise OverflowError(f"{v} does not fit int64")
    return _varint(v & _MASK64)


def _key(field: int, wire: int) -> bytes:
    return _varint(field << 3 | wire)


def _packed(field: int, payload: bytes) -> bytes:
    return _key(field, _LEN) + _varint(len(payload)) + payload if payload else b""


def encode(batch: m.SampleBatch) -> bytes:
    """Serialise a batch as the protobuf ``walkweigh.v1.SampleBatch``.

    Raises
    ------
    ValueError
        A value protobuf's field types cannot hold: an integer beyond int64 (a flag beyond
        uint32, or negative), a scale that is not encodable as UTF-8. The caller records such a
        batch as JSON instead.
    """
    try:
        t = np.asarray(batch.sample_t_ns, dtype=_I64)
        x = np.array(batch.force_kg, dtype=_F64)  # None -> NaN
        flags = np.asarray(batch.flags, dtype=_U32)
        t_ns = _Q.pack(batch.t_ns)
        head = (_key(1, _VARINT) + _int64(batch.seq) + _key(2, _FIXED64) + t_ns)
        scale = batch.scale.encode("utf-8")
        rate = _D.pack(batch.rate_hz)
        tail = _key(8, _VARINT) + _int64(batch.first_index)
    except (OverflowError, struct.error, TypeError) as exc:
        raise ValueError(f"batch {batch.seq} does not fit the protobuf SampleBatch: {exc}") from None
    x[~np.isfinite(x)] = np.nan
    return b"".join((
        head, _key(3, _LEN), _varint(len(scale)), scale, _key(4, _FIXED64), rate,
        _packed(5, t.tobytes()), _packed(6, x.tobytes()), _packed(7, flags.tobytes()), tail,
    ))


def _read_varint(data: bytes, pos: int) -> tuple[int, int]:
    b = data[pos]
    if b < 0x80:
        return b, pos + 1
    value = b & 0x7F
    shift = 7
    pos += 1
    while True:
        b = data[pos]
        pos += 1
        value |= (b & 0x7F) << shift
        if b < 0x80:
            return value, pos
        shift += 7
        if shift > 63:
            raise DecodeError("varint longer than 10 bytes")


def _signed(v: int) -> int:
    v &= _MASK64
    return v - (1 << 64) if v >> 63 else v


def _array(data: bytes, spans: list[tuple[int, int]], dtype: np.dtype, field: int) -> np.ndarray:
    if not spans:
        return _EMPTY[dtype.char]
    if len(spans) == 1:
        start, end = spans[0]
        if (end - start) % dtype.itemsize:
            raise DecodeError(f"field {field} holds {end - start} bytes, not whole values")
        return np.frombuffer(data, dtype, (end - start) // dtype.itemsize, start)
    raw = b"".join(data[a:b] for a, b in spans)
    if len(raw) % dtype.itemsize:
        raise DecodeError(f"field {field} holds {len(raw)} bytes, not whole values")
    return np.frombuffer(raw, dtype)


def _empty(dtype: np.dtype) -> np.ndarray:
    a = np.zeros(0, dtype)
    a.flags.writeable = False
    return a


_EMPTY = {d.char: _empty(d) for d in (_I64, _F64, _U32)}
_FIXED_SIZE = {_FIXED64: 8, _FIXED32: 4}


def decode_fields(data: bytes) -> SampleFields:
    """Parse a protobuf ``walkweigh.v1.SampleBatch`` without building a list.

    Raises
    ------
    DecodeError
        The bytes are not a valid protobuf message of this type (cut short, a wire type that
        does not match a field, a packed field whose length is not a whole number of values,
        a scale that is not UTF-8), or fail the batch's own checks (as many sample times as
        forces, flags for every sample or none, a finite rate > 0).
    """
    # About 86,400 of these make a day: single-byte keys and lengths are read inline, and a
    # packed field is viewed where it lies (np.frombuffer with an offset), not copied.
    seq = t_ns = first_index = 0
    scale = b""
    rate = 0.0
    spans: tuple[list[tuple[int, int]], ...] = ([], [], [])  # fields 5, 6, 7
    n = len(data)
    pos = 0
    try:
        while pos < n:
            key = data[pos]
            pos += 1
            if key >= 0x80:
                key, pos = _read_varint(data, pos - 1)
            field, wire = key >> 3, key & 7
            if wire == _LEN:
                size = data[pos]
                pos += 1
                if size >= 0x80:
                    size, pos = _read_varint(data, pos - 1)
                end = pos + size
                if end > n:
                    raise DecodeError(f"field {field} runs past the end")
                if 5 <= field <= 7:
                    spans[field - 5].append((pos, end))
                elif field == 3:
                    scale = data[pos:end]
                elif 1 <= field <= 8:
                    raise DecodeError(f"field {field} is not length-delimited")
            elif wire == _VARINT:
                v, pos = _read_varint(data, pos)
                if field == 1:
                    seq = _signed(v)
                elif field == 8:
                    first_index = _signed(v)
                elif 2 <= field <= 7:
                    raise DecodeError(f"field {field} is not a varint")
                continue
            elif wire in _FIXED_SIZE:
                end = pos + _FIXED_SIZE[wire]
                if end > n:
                    raise DecodeError(f"field {field} runs past the end")
                if wire == _FIXED64 and field == 2:
                    (t_ns,) = _Q.unpack_from(data, pos)
                elif wire == _FIXED64 and field == 4:
                    (rate,) = _D.unpack_from(data, pos)
                elif (wire == _FIXED64 and field in (5, 6)) or (wire == _FIXED32 and field == 7):
                    spans[field - 5].append((pos, end))  # one element of a field written unpacked
                elif 1 <= field <= 8:
                    raise DecodeError(f"field {field} has wire type {wire}")
            else:  # groups (3, 4) are not in proto3; 6 and 7 are not wire types
                raise DecodeError(f"wire type {wire} of field {field}")
            pos = end
        t = _array(data, spans[0], _I64, 5)
        x = _array(data, spans[1], _F64, 6)
        flags = _array(data, spans[2], _U32, 7)
        text = scale.decode("utf-8")
    except IndexError:
        raise DecodeError("message cut short") from None
    except UnicodeDecodeError as exc:
        raise DecodeError(f"scale is not UTF-8: {exc}") from None
    if t.size != x.size:
        raise DecodeError(f"{t.size} sample times but {x.size} forces")
    if flags.size and flags.size != x.size:
        raise DecodeError(f"{flags.size} flags for {x.size} samples")
    if not (math.isfinite(rate) and rate > 0):
        raise DecodeError(f"rate_hz must be finite and > 0, not {rate}")
    return SampleFields(seq, t_ns, text, rate, t, x, flags, first_index)


def decode(data: bytes) -> m.SampleBatch:
    """Parse a protobuf ``walkweigh.v1.SampleBatch`` into the struct (non-finite forces: ``None``).

    Raises
    ------
    DecodeError
        As :func:`decode_fields`.
    """
    f = decode_fields(data)
    force: list[float | None] = f.force_kg.tolist()
    for i in np.flatnonzero(~np.isfinite(f.force_kg)).tolist():
        force[i] = None
    return m.SampleBatch(seq=f.seq, t_ns=f.t_ns, scale=f.scale, rate_hz=f.rate_hz,
                         sample_t_ns=f.sample_t_ns.tolist(), force_kg=force, flags=f.flags.tolist(),
                         first_index=f.first_index)


def _field(name: str, number: int, type_: int, repeated: bool = False) -> bytes:
    # google.protobuf.FieldDescriptorProto: name 1, number 3, label 4, type 5, json_name 10
    json_name = name.split("_")[0] + "".join(p.capitalize() for p in name.split("_")[1:])
    return b"".join((
        _key(1, _LEN), _varint(len(name)), name.encode(),
        _key(3, _VARINT), _varint(number),
        _key(4, _VARINT), _varint(3 if repeated else 1),  # LABEL_REPEATED, LABEL_OPTIONAL
        _key(5, _VARINT), _varint(type_),
        _key(10, _LEN), _varint(len(json_name)), json_name.encode(),
    ))


def _len_field(number: int, payload: bytes) -> bytes:
    return _key(number, _LEN) + _varint(len(payload)) + payload


# FieldDescriptorProto.Type values
_TYPE_DOUBLE, _TYPE_INT64, _TYPE_FIXED32, _TYPE_STRING, _TYPE_SFIXED64 = 1, 3, 7, 9, 16


def _file_descriptor_set() -> bytes:
    fields = b"".join(_len_field(2, f) for f in (
        _field("seq", 1, _TYPE_INT64),
        _field("t_ns", 2, _TYPE_SFIXED64),
        _field("scale", 3, _TYPE_STRING),
        _field("rate_hz", 4, _TYPE_DOUBLE),
        _field("sample_t_ns", 5, _TYPE_SFIXED64, repeated=True),
        _field("force_kg", 6, _TYPE_DOUBLE, repeated=True),
        _field("flags", 7, _TYPE_FIXED32, repeated=True),
        _field("first_index", 8, _TYPE_INT64),
    ))
    message = _len_field(1, b"SampleBatch") + fields  # DescriptorProto: name 1, field 2
    # FileDescriptorProto: name 1, package 2, message_type 4, syntax 12
    file = (_len_field(1, b"walkweigh/v1/sample_batch.proto") + _len_field(2, PACKAGE.encode())
            + _len_field(4, message) + _len_field(12, b"proto3"))
    return _len_field(1, file)  # FileDescriptorSet: file 1


#: The MCAP schema data: a serialised ``google.protobuf.FileDescriptorSet`` of the message.
FILE_DESCRIPTOR_SET = _file_descriptor_set()
