"""MCAP recording: write what crossed the bus, read it back, recover a file cut short.

Every channel's topic is the Zenoh key expression. Raw sample batches are recorded in protobuf
(:mod:`shared.samples_pb`: message encoding ``protobuf``, schema ``walkweigh.v1.SampleBatch``,
a ``FileDescriptorSet``), so ``walkweigh process`` reads their samples straight into arrays;
a batch protobuf's types cannot hold (an integer beyond int64) is recorded as JSON. Every other
message is recorded as it crossed the bus: message encoding ``json``, schema the message type's
JSON Schema (encoding ``jsonschema``) under the versioned schema name (``walkweigh.TagRead/1``).
Both are self-describing: Foxglove and ``@mcap/core`` open the files without this code.
Readers accept both forms of a batch (recordings made before the protobuf one are JSON).
Default index types are kept: the TypeScript reader needs them.

A crash must lose at most about one second: the recorder closes the open chunk every
``flush_s`` (``Writer.flush``, mcap >= 1.6). A file whose writer was killed has no footer;
:func:`read_messages` then falls back to a non-seeking read of every complete chunk, and
:func:`recover` copies those into a valid, indexed file.
"""

from __future__ import annotations

import logging
import struct
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, NamedTuple

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Chunk
from mcap.stream_reader import get_chunk_data_stream
from mcap.summary import Summary
from mcap.writer import Writer

from shared import messages as m
from shared import samples_pb as pb

log = logging.getLogger(__name__)

PROFILE = "walkweigh"
LIBRARY = "walkweigh"
MESSAGE_ENCODING_JSON = m.MESSAGE_ENCODING
MESSAGE_ENCODING_PROTOBUF = pb.MESSAGE_ENCODING


def encode_for_recording(msg: m.Message) -> tuple[str, bytes]:
    """The message encoding and payload a recording holds for ``msg``.

    A sample batch is protobuf (:mod:`shared.samples_pb`), or JSON when protobuf's types cannot
    hold it; every other message is its bus JSON.
    """
    if isinstance(msg, m.SampleBatch):
        try:
            return MESSAGE_ENCODING_PROTOBUF, pb.encode(msg)
        except ValueError:
            pass
    return MESSAGE_ENCODING_JSON, m.encode(msg)


def transcode_for_recording(schema: str, data: bytes) -> tuple[str, bytes]:
    """The message encoding and payload a recording holds for bus JSON ``data`` of ``schema``.

    A sample batch that decodes is re-encoded as protobuf; anything else (another type, a batch
    that does not decode or does not fit protobuf) is kept as the JSON that came.
    """
    if schema == m.SampleBatch.SCHEMA:
        try:
            batch = m.decode(m.SampleBatch, data)
            assert isinstance(batch, m.SampleBatch)
            return MESSAGE_ENCODING_PROTOBUF, pb.encode(batch)
        except ValueError:  # msgspec's DecodeError and ValidationError are ValueErrors
            pass
    return MESSAGE_ENCODING_JSON, data


def _recordable(schema: str, encoding: str) -> bool:
    """Whether walkweigh writes (and reads) messages of ``schema`` in ``encoding``."""
    if encoding == MESSAGE_ENCODING_JSON:
        return schema in m.BY_SCHEMA
    return encoding == MESSAGE_ENCODING_PROTOBUF and schema == m.SampleBatch.SCHEMA


def _schema_name(name: str, encoding: str) -> str:
    """A file's schema name as a :class:`Record` gives it: protobuf batches as ``walkweigh.SampleBatch/1``."""
    if encoding == pb.SCHEMA_ENCODING and name == pb.SCHEMA_NAME:
        return m.SampleBatch.SCHEMA
    return name


@dataclass(frozen=True)
class Record:
    """One message read back from a recording.

    Attributes
    ----------
    topic : str
        Key expression it was published on.
    schema : str
        Versioned schema name of walkweigh's message type (a protobuf batch's schema,
        ``walkweigh.v1.SampleBatch``, is given as ``walkweigh.SampleBatch/1``); a foreign
        schema's name as the file has it.
    log_time_ns : int
        When the recorder received it.
    publish_time_ns : int
        Its source time (``t_ns``).
    data : bytes
        The payload: the JSON as it crossed the bus, or a batch's protobuf.
    message_encoding : str
        The channel's message encoding (``json``, or ``protobuf`` for sample batches).
    """

    topic: str
    schema: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes
    message_encoding: str = MESSAGE_ENCODING_JSON

    def decode(self) -> m.Message:
        """Decode the payload as its registered message type.

        Raises
        ------
        KeyError
            The schema is not one of walkweigh's message types.
        ValueError
            The payload does not match the schema (``msgspec.ValidationError``,
            ``msgspec.DecodeError``, :class:`shared.samples_pb.DecodeError`), or the message
            encoding is not one walkweigh writes for it.
        """
        kind = m.BY_SCHEMA[self.schema]
        if self.message_encoding == MESSAGE_ENCODING_PROTOBUF and kind is m.SampleBatch:
            return pb.decode(self.data)
        if self.message_encoding != MESSAGE_ENCODING_JSON:
            raise ValueError(f"{self.schema} in message encoding {self.message_encoding!r}")
        return m.decode(kind, self.data)


class McapWriter:
    """An MCAP file with walkweigh's schemas, written one message at a time.

    Parameters
    ----------
    path : Path
        File to create (overwritten).
    chunk_size : int
        Chunk size in bytes; chunks are also closed by :meth:`flush`.
    """

    def __init__(self, path: Path, chunk_size: int = 256 * 1024) -> None:
        self.path = Path(path)
        self._stream: BinaryIO = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._writer = Writer(self._stream, chunk_size=chunk_size)
        self._writer.start(profile=PROFILE, library=LIBRARY)
        self._schemas: dict[tuple[str, str], int] = {}
        # One channel per topic and message encoding: a batch protobuf cannot hold goes on a
        # JSON channel of its topic.
        self._channels: dict[tuple[str, str, str], int] = {}
        self.messages = 0

    def _channel(self, topic: str, schema: str, encoding: str) -> int:
        cid = self._channels.get((topic, schema, encoding))
        if cid is None:
            if not _recordable(schema, encoding):
                raise ValueError(f"walkweigh does not record {schema!r} in encoding {encoding!r}")
            sid = self._schemas.get((schema, encoding))
            if sid is None:
                if encoding == MESSAGE_ENCODING_PROTOBUF:
                    sid = self._writer.register_schema(pb.SCHEMA_NAME, pb.SCHEMA_ENCODING,
                                                       pb.FILE_DESCRIPTOR_SET)
                else:
                    sid = self._writer.register_schema(schema, m.SCHEMA_ENCODING,
                                                       m.schema_json(m.BY_SCHEMA[schema]))
                self._schemas[(schema, encoding)] = sid
            cid = self._writer.register_channel(topic, encoding, sid)
            self._channels[(topic, schema, encoding)] = cid
        return cid

    def write(self, topic: str, schema: str, data: bytes, log_time_ns: int, publish_time_ns: int,
              sequence: int = 0, encoding: str = MESSAGE_ENCODING_JSON) -> None:
        """Append one message, already encoded (JSON, or ``encoding`` ``protobuf`` for a batch).

        Raises
        ------
        ValueError
            ``schema`` is not walkweigh's, or not written in ``encoding``.
        """
        cid = self._channel(topic, schema, encoding)
        self._writer.add_message(cid, log_time_ns, data, publish_time_ns, sequence & 0xFFFFFFFF)
        self.messages += 1

    def write_message(self, topic: str, msg: m.Message, log_time_ns: int | None = None) -> None:
        """Encode (:func:`encode_for_recording`) and append one message; log time defaults to its
        source time.
        """
        encoding, data = encode_for_recording(msg)
        self.write(topic, msg.SCHEMA, data, msg.t_ns if log_time_ns is None else log_time_ns,
                   msg.t_ns, msg.seq, encoding)

    def flush(self) -> None:
        """Close the open chunk and push it to disk: a crash after this loses nothing before."""
        self._writer.flush()
        self._stream.flush()

    def size_bytes(self) -> int:
        """Bytes written so far."""
        return self._stream.tell()

    def close(self) -> None:
        """Write the summary and footer and close the file."""
        if self._stream.closed:
            return
        self._writer.finish()
        self._stream.close()

    def abandon(self) -> None:
        """Close the file without its summary (after a write error): complete chunks stay readable."""
        if self._stream.closed:
            return
        try:
            self._stream.close()
        except OSError:
            # The buffered tail could not be written either: what reached the disk stays.
            pass

    def __enter__(self) -> McapWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class RotatingRecorder:
    """Record to a folder of MCAP files, rotated by time and size, flushed periodically.

    Files are named ``<prefix>-<UTC start time>.mcap``.

    Parameters
    ----------
    folder : Path
        Where the files go (created).
    prefix : str
        File name prefix (e.g. the scale name).
    rotate_s : float
        Start a new file after this many seconds.
    rotate_bytes : int
        Start a new file after this many bytes.
    flush_s : float
        Close the open chunk at least this often.
    clock : callable
        Monotonic time in seconds (injectable for tests).
    retry_s : float
        After a write error (disk full, I/O error), try a new file this often.

    Notes
    -----
    A write error never propagates: the recorder logs it at ERROR once, abandons the file (its
    complete chunks stay readable; a file left with none is removed), drops and counts the
    messages (``dropped``, reason in ``error``) and tries a new file every ``retry_s``, so a
    full disk does not crash the service that records.
    """

    def __init__(self, folder: Path, prefix: str, rotate_s: float = 3600.0,
                 rotate_bytes: int = 512 * 2**20, flush_s: float = 1.0,
                 clock: Callable[[], float] = time.monotonic, retry_s: float = 5.0) -> None:
        if rotate_s <= 0 or rotate_bytes <= 0 or flush_s <= 0 or retry_s <= 0:
            raise ValueError("rotate_s, rotate_bytes, flush_s and retry_s must be > 0")
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.prefix = prefix
        self.rotate_s = rotate_s
        self.rotate_bytes = rotate_bytes
        self.flush_s = flush_s
        self._clock = clock
        self._writer: McapWriter | None = None
        self._opened = 0.0
        self._flushed = 0.0
        self.files: list[Path] = []
        self.retry_s = retry_s
        self._retry_at: float | None = None
        #: Messages not recorded because writing failed.
        self.dropped = 0
        #: The last write error ("" when none).
        self.error = ""

    def _new_file(self) -> McapWriter:
        stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime())
        path = self.folder / f"{self.prefix}-{stamp}.mcap"
        n = 1
        while path.exists() or path in self.files:
            path = self.folder / f"{self.prefix}-{stamp}-{n}.mcap"
            n += 1
        self.files.append(path)
        log.info("recording to %s", path)
        self._opened = self._flushed = self._clock()
        return McapWriter(path)

    @property
    def current(self) -> Path | None:
        """The file being written."""
        return self._writer.path if self._writer else None

    def write(self, topic: str, schema: str, data: bytes, log_time_ns: int, publish_time_ns: int,
              sequence: int = 0, encoding: str = MESSAGE_ENCODING_JSON) -> bool:
        """Append one message, rotating first if the current file is old or large enough.

        ``data`` is encoded in ``encoding`` (see :meth:`McapWriter.write`).

        Returns
        -------
        bool
            False if it was dropped (writing failed now or recently; see the class notes).
        """
        now = self._clock()
        if self._retry_at is not None:
            if now < self._retry_at:
                self.dropped += 1
                return False
            self._retry_at = None
        try:
            if self._writer is not None and (
                now - self._opened >= self.rotate_s or self._writer.size_bytes() >= self.rotate_bytes
            ):
                self._writer.close()
                self._writer = None
            if self._writer is None:
                self._writer = self._new_file()
            self._writer.write(topic, schema, data, log_time_ns, publish_time_ns, sequence, encoding)
        except OSError as exc:
            self._fail(exc, now)
            self.dropped += 1
            return False
        self.tick(now)
        return self._retry_at is None

    def _fail(self, exc: OSError, now: float) -> None:
        if not self.error:
            log.error("recording to %s failed: %s; messages are dropped (counted) and a new file "
                      "is tried every %g s", self.folder, exc, self.retry_s)
        self.error = str(exc)
        self._retry_at = now + self.retry_s
        writer, self._writer = self._writer, None
        if writer is None:
            return
        writer.abandon()
        try:
            # A file that holds no complete chunk is noise: remove it.
            if next(read_records(writer.path), None) is None:
                writer.path.unlink(missing_ok=True)
                self.files.remove(writer.path)
        except (OSError, ValueError):
            writer.path.unlink(missing_ok=True)
            if writer.path in self.files:
                self.files.remove(writer.path)

    def tick(self, now: float | None = None) -> None:
        """Flush if the last flush is older than ``flush_s`` (call this from a timer too)."""
        now = self._clock() if now is None else now
        if self._writer is not None and now - self._flushed >= self.flush_s:
            try:
                self._writer.flush()
            except OSError as exc:
                self._fail(exc, now)
                return
            self._flushed = now
            if self.error:
                log.info("recording to %s works again (%d messages were dropped)",
                         self._writer.path, self.dropped)
                self.error = ""

    def close(self) -> None:
        """Finish the current file."""
        if self._writer is not None:
            try:
                self._writer.close()
            except OSError as exc:
                self._fail(exc, self._clock())
            self._writer = None


def _records(reader_iter: Iterator) -> Iterator[Record]:
    for schema, channel, message in reader_iter:
        yield Record(
            topic=channel.topic,
            schema=_schema_name(schema.name, schema.encoding) if schema is not None else "",
            log_time_ns=message.log_time,
            publish_time_ns=message.publish_time,
            data=bytes(message.data),
            message_encoding=channel.message_encoding,
        )


_RECORD_HEAD = struct.Struct("<BQ")  # opcode, length
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_OP_MESSAGE = 0x05


def _indexed_records(f: BinaryIO, summary: Summary, topics: list[str] | None) -> Iterator[Record]:
    """The messages of an indexed file in file order, each chunk parsed in one pass.

    The same records, in the same order, as ``SeekingReader.iter_messages(log_time_order=False)``
    gives (a test holds them equal), at a fraction of the cost: mcap's reader builds a Python
    object per record and passes each message through a queue, ~20 us a message, a fifth of
    the time ``walkweigh process`` took for a day.  Chunk records are read, decompressed and
    checked against their CRC by mcap's own code.  The chunk index must list, in file order and
    without overlap, chunk records of the lengths it gives (else ``ValueError`` before any
    message); a chunk is parsed whole before its messages are given, so a damaged one (whatever
    its decompressor or the CRC check raises) gives none, and the caller can go on in file
    order from the chunks before it.
    """
    channels = {}
    for cid, ch in summary.channels.items():
        sch = summary.schemas[ch.schema_id] if ch.schema_id else None
        channels[cid] = (ch.topic, _schema_name(sch.name, sch.encoding) if sch else "", ch.message_encoding)
    wanted = set(topics) if topics else None
    end = 0
    for index in summary.chunk_indexes:
        f.seek(index.chunk_start_offset)
        head = f.read(_RECORD_HEAD.size)
        if (index.chunk_start_offset < end or len(head) < _RECORD_HEAD.size
                or _RECORD_HEAD.unpack(head) != (0x06, index.chunk_length - _RECORD_HEAD.size)):
            raise ValueError(f"chunk index does not match the chunk at {index.chunk_start_offset}")
        end = index.chunk_start_offset + index.chunk_length
    for index in summary.chunk_indexes:
        f.seek(index.chunk_start_offset + _RECORD_HEAD.size)
        # the CRC of every chunk is checked: a flipped bit in a packed float is still a valid
        # float, and a silently wrong sample must not reach a weight (~0.1 s a day)
        stream, size = get_chunk_data_stream(Chunk.read(ReadDataStream(f)), validate_crc=True)
        data = stream.read(size)
        found: list[Record] = []
        pos = 0
        while pos < size:
            op, length = _RECORD_HEAD.unpack_from(data, pos)
            body = pos + _RECORD_HEAD.size
            pos = body + length
            if op != _OP_MESSAGE:
                continue
            if pos > size:
                raise ValueError(f"a message runs past the end of chunk {index.chunk_start_offset}")
            cid, _seq, log_time, publish_time = _MESSAGE_HEAD.unpack_from(data, body)
            topic, schema, encoding = channels[cid]
            if wanted is None or topic in wanted:
                found.append(Record(topic=topic, schema=schema, log_time_ns=log_time,
                                    publish_time_ns=publish_time,
                                    data=data[body + _MESSAGE_HEAD.size : pos], message_encoding=encoding))
        yield from found


@dataclass
class ReadReport:
    """What reading a recording found besides the messages.

    Attributes
    ----------
    truncated : bool
        The file had no footer (its writer was killed) or a damaged chunk; only the complete
        chunks before the damage were read.
    error : str
        Why reading stopped early, if it did.
    skipped : int
        Messages a reader of walkweigh messages could not use and skipped: a foreign schema,
        another message encoding, a payload that does not decode as its schema (counted by
        the caller that decodes, e.g. :func:`services.pipeline.raw_events`).
    """

    truncated: bool = False
    error: str = ""
    skipped: int = 0


def _identity(rec: Record) -> tuple[str, int, int, bytes]:
    return rec.topic, rec.log_time_ns, rec.publish_time_ns, rec.data


def _given(f: BinaryIO, reader, topics: list[str] | None, n: int) -> Counter:
    """The first ``n`` records the indexed reader gave (it gives them again, in the same order)."""
    given: Counter = Counter()
    for k, rec in enumerate(_indexed_records(f, reader.get_summary(), topics), 1):
        given[_identity(rec)] += 1
        if k == n:  # before asking for more: the next chunk is the damaged one
            break
    return given


def read_records(path: str | Path, topics: list[str] | None = None,
                 report: ReadReport | None = None) -> Iterator[Record]:
    """Yield every message of a recording in file order.

    A file without its footer (writer killed), or with a damaged chunk, is read up to its
    last complete, intact chunk; the loss is noted in ``report`` and logged, never raised. No
    message is yielded twice.

    Raises
    ------
    ValueError
        The file is not an MCAP file at all.
    """
    report = report if report is not None else ReadReport()
    path = Path(path)
    with open(path, "rb") as f:
        try:
            reader = make_reader(f)
            summary_ok = reader.get_summary() is not None
        except Exception as exc:  # noqa: BLE001 - a damaged summary raises many kinds
            summary_ok = False
            first = f"{type(exc).__name__}: {exc}"
        else:
            first = ""
        done = 0
        if summary_ok:
            try:
                for rec in _indexed_records(f, reader.get_summary(), topics):
                    yield rec
                    done += 1
                return
            except Exception as exc:  # noqa: BLE001 - a damaged chunk raises whatever its decompressor does
                first = f"{type(exc).__name__}: {exc}"
        f.seek(0)
        magic = f.read(8)
        if magic != b"\x89MCAP0\r\n":
            raise ValueError(f"{path} is not an MCAP file")
        f.seek(0)
        report.truncated = True
        log.warning("%s has no valid summary or a damaged chunk (%s): reading complete chunks only",
                    path, first)
        given = _given(f, reader, topics, done) if done else Counter()
        f.seek(0)
        wanted = set(topics) if topics else None
        try:
            for rec in _records(NonSeekingReader(f, validate_crcs=True).iter_messages(log_time_order=False)):
                if wanted is None or rec.topic in wanted:
                    # What the indexed reader already gave, before it met the damage, is not
                    # given again (matched by identity, not by count: the damage can make the
                    # stream reader see a message that is not one, e.g. a flipped opcode)
                    key = _identity(rec)
                    if given[key]:
                        given[key] -= 1
                        continue
                    yield rec
        except Exception as exc:  # noqa: BLE001 - a cut or damaged file raises many kinds
            report.error = f"{type(exc).__name__}: {exc}"


def recover(src: str | Path, dst: str | Path) -> tuple[int, ReadReport]:
    """Copy every readable message of ``src`` into a new, valid, indexed file ``dst``.

    Returns
    -------
    count : int
        Messages copied.
    report : ReadReport
        Whether the source was truncated and where reading stopped.
    """
    report = ReadReport()
    count = 0
    with McapWriter(Path(dst)) as out:
        for rec in read_records(src, report=report):
            if not _recordable(rec.schema, rec.message_encoding):
                continue
            out.write(rec.topic, rec.schema, rec.data, rec.log_time_ns, rec.publish_time_ns,
                      encoding=rec.message_encoding)
            count += 1
    return count, report


_RAW_SCHEMAS = (m.SampleBatch.SCHEMA, m.TagRead.SCHEMA)


class SampleArrays(NamedTuple):
    """A sample batch of a recording as arrays (``raw_inputs(..., arrays=True)``).

    ``force_kg`` holds NaN where the batch had ``None``; the other fields are the batch's. The
    arrays of a protobuf batch are read-only views of its recorded bytes.
    """

    scale: str
    rate_hz: float
    t_ns: np.ndarray
    force_kg: np.ndarray


def raw_inputs(path: str | Path, report: ReadReport | None = None, arrays: bool = False
               ) -> Iterator[m.SampleBatch | SampleArrays | m.TagRead]:
    """The raw samples and tag reads of a recording, in time order (what replay and process feed).

    Only the first scale found is processed; other scales' messages are counted and logged.
    Messages of a foreign schema or encoding, and payloads that do not decode as their schema,
    are skipped and counted in ``report.skipped``; walkweigh's other messages (crossings,
    weights, health...) are not input and are passed over silently.  With ``arrays`` the
    sample batches come as :class:`SampleArrays` (what ``process`` needs; a day of samples
    held as arrays takes a fraction of the memory of the decoded lists). Sample batches are
    read in both forms, protobuf and JSON; a protobuf batch comes as arrays without a Python
    object per sample.
    """
    report = report if report is not None else ReadReport()
    # Kept apart in flat lists (time keys, arrays, rates), not as a tuple per message: a day holds
    # 86,400 batches, and tuples would be objects the cyclic garbage collector walks again and
    # again (a tenth of a day's process time); ints, floats and arrays are not.
    keys: list[int] = []
    held: list[m.SampleBatch | m.TagRead | np.ndarray | None] = []  # the message, or a batch's times
    forces: list[np.ndarray | None] = []
    rates: list[float] = []
    scale = None
    others = 0
    # None: not input, passed over; True: a protobuf batch
    kinds: dict[tuple[str, str], type[m.Message] | bool | None] = {}
    for rec in read_records(path, report=report):
        key = (rec.schema, rec.message_encoding)
        if key not in kinds:
            if not _recordable(rec.schema, rec.message_encoding):
                report.skipped += 1
                log.warning("skipping a message on %s: schema %r, encoding %r is not walkweigh's",
                            rec.topic, rec.schema, rec.message_encoding)
                continue
            if rec.message_encoding == MESSAGE_ENCODING_PROTOBUF:
                kinds[key] = True
            else:
                kinds[key] = m.BY_SCHEMA[rec.schema] if rec.schema in _RAW_SCHEMAS else None
        kind = kinds[key]
        if kind is None:
            continue
        if kind is True and arrays:
            try:
                f = pb.decode_fields(rec.data)
            except pb.DecodeError as exc:
                report.skipped += 1
                log.warning("skipping a bad %s message on %s: %s", rec.schema, rec.topic, exc)
                continue
            if scale is None:
                scale = f.scale
            elif f.scale != scale:
                others += 1
                continue
            if f.sample_t_ns.size:
                keys.append(int(f.sample_t_ns[-1]))
                held.append(f.sample_t_ns)
                forces.append(f.force_kg)
                rates.append(f.rate_hz)
            continue
        try:
            msg = pb.decode(rec.data) if kind is True else m.decode(kind, rec.data)  # type: ignore[arg-type]
        except Exception as exc:  # noqa: BLE001 - a bad message is skipped, counted, logged
            report.skipped += 1
            log.warning("skipping a bad %s message on %s: %s", rec.schema, rec.topic, exc)
            continue
        assert isinstance(msg, m.SampleBatch | m.TagRead)
        if scale is None:
            scale = msg.scale
        elif msg.scale != scale:
            others += 1
            continue
        if isinstance(msg, m.TagRead):
            keys.append(msg.t_ns)
        elif msg.sample_t_ns:
            keys.append(msg.sample_t_ns[-1])
            if arrays:
                held.append(np.array(msg.sample_t_ns, np.int64))
                forces.append(np.array(msg.force_kg, np.float64))
                rates.append(msg.rate_hz)
                continue
        else:
            continue
        held.append(msg)
        forces.append(None)
        rates.append(0.0)
    if others:
        log.warning("%d messages of other scales than %s were not processed", others, scale)
    try:  # time, then file order
        order = np.argsort(np.array(keys, dtype=np.int64), kind="stable").tolist()
    except OverflowError:  # a time beyond int64 in a damaged or foreign file
        order = sorted(range(len(keys)), key=keys.__getitem__)
    for i in order:
        x = forces[i]
        yield held[i] if x is None else SampleArrays(scale, rates[i], held[i], x)  # type: ignore[arg-type]
