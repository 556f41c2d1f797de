"""Every message that crosses the walkweigh bus, as frozen typed structs.

Each message type has a versioned schema name (``walkweigh.<Type>/<version>``). One codec
(``msgspec`` JSON) produces both the bytes that travel on Zenoh and the JSON Schema that the
MCAP recorder registers, so a recording describes exactly what the bus carried and any
jsonschema-aware reader (Foxglove, ``@mcap/core``) can open it without this code. Raw sample
batches alone are recorded in protobuf instead (:mod:`shared.samples_pb`, same fields), so
that they are read back into arrays without a Python object per sample.

Conventions
-----------
- Times are integer nanoseconds since the Unix epoch (``t_ns``), as MCAP's ``log_time``.
- Every message carries its source time ``t_ns`` and a per-publisher sequence number ``seq``
  (0, 1, 2, ... on each key), so a gap is detected, never silently skipped.
- Units are in field names (``force_kg``, ``rate_hz``, ``weight_kg``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import ClassVar

import msgspec
import numpy as np

SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"


class Message(msgspec.Struct, frozen=True, kw_only=True):
    """Base of all bus messages: source time and sequence number.

    Attributes
    ----------
    seq : int
        Sequence number of this message on its key, starting at 0 for each publisher.
    t_ns : int
        Source time in ns since the epoch (for a batch: the time of its first sample).
    """

    SCHEMA: ClassVar[str] = ""
    seq: int
    t_ns: int


class SampleBatch(Message, frozen=True, kw_only=True):
    """A batch of raw force samples from one scale.

    Attributes
    ----------
    scale : str
        Scale identifier.
    rate_hz : float
        Nominal (or estimated) sample rate in Hz.
    sample_t_ns : list[int]
        Time of each sample, ns since the epoch, non-decreasing; same length as ``force_kg``.
    force_kg : list[float or None]
        Force on the platform in kg (calibrated, zero not tracked). ``None`` (JSON null) marks an
        invalid sample (NaN or inf at the source); ``np.asarray(..., dtype=float)`` turns it into NaN.
    flags : list[int]
        Per-sample indicator flags (bit 0 motion, bit 1 overload, bit 2 net); empty when the
        source reports none.
    first_index : int
        Index of the first sample in the scale's sample stream (gap detection across batches).
    """

    SCHEMA: ClassVar[str] = "walkweigh.SampleBatch/1"
    scale: str
    rate_hz: float
    sample_t_ns: list[int]
    force_kg: list[float | None]
    flags: list[int] = []
    first_index: int = 0

    def __post_init__(self) -> None:
        # Checked at decode too (msgspec runs this and reports a ValidationError), so a
        # malformed batch is a counted rejection at the subscriber, not a crash of the core.
        if len(self.sample_t_ns) != len(self.force_kg):
            raise ValueError(f"{len(self.sample_t_ns)} sample times but {len(self.force_kg)} forces")
        if self.flags and len(self.flags) != len(self.force_kg):
            raise ValueError(f"{len(self.flags)} flags for {len(self.force_kg)} samples")
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"rate_hz must be finite and > 0, not {self.rate_hz}")


def batch_rate_hz(batch: SampleBatch, tolerance: float = 0.1) -> float:
    """The sample rate a batch shows, Hz: its timestamps' median step, else its ``rate_hz``.

    A scale can send at another rate than it is configured for (an indicator set to 200 Hz
    behind a configuration that says 100 Hz): the segmenter's windows are designed from the
    rate, so it must be the one the samples have. The declared rate is kept when the
    timestamps agree with it within ``tolerance`` (relative) or are too few to say (fewer
    than 4 positive steps).

    Parameters
    ----------
    batch : SampleBatch
        The batch.
    tolerance : float
        Relative disagreement tolerated, > 0.

    Returns
    -------
    float
        Rate in Hz, finite and > 0.
    """
    return observed_rate_hz(batch.sample_t_ns, batch.rate_hz, tolerance)


def observed_rate_hz(sample_t_ns: Sequence[int] | np.ndarray, declared_hz: float,
                     tolerance: float = 0.1) -> float:
    """:func:`batch_rate_hz` on bare timestamps (a list or an int64 array give the same rate)."""
    if not tolerance > 0:
        raise ValueError(f"tolerance must be > 0, not {tolerance}")
    d = np.diff(np.asarray(sample_t_ns, dtype=np.int64))
    steps = np.sort(d[d > 0])
    if steps.size < 4:
        return declared_hz
    seen = 1e9 / int(steps[steps.size // 2])
    return declared_hz if abs(seen / declared_hz - 1) <= tolerance else seen


FLAG_MOTION = 1
FLAG_OVERLOAD = 2
FLAG_NET = 4


class TagRead(Message, frozen=True, kw_only=True):
    """One RFID read of an ISO 11784 ear tag.

    Attributes
    ----------
    scale : str
        Scale identifier.
    tag : str
        The 15-digit ISO 11784 form (country code + national id).
    raw : str
        What the reader sent, for diagnosis.
    """

    SCHEMA: ClassVar[str] = "walkweigh.TagRead/1"
    scale: str
    tag: str
    raw: str = ""


class Crossing(Message, frozen=True, kw_only=True):
    """One cow's crossing of the platform, as the segmenter found it.

    ``t_ns`` is the end of the crossing section. The chosen interval is half-open
    ``[t_start_ns, t_end_ns)``; ``samples_kg`` holds the raw force of that interval.

    Attributes
    ----------
    index : int
        Crossing number on this scale, in order of publication.
    tag : str or None
        Tag of the cow, or None when no read could be tied to the crossing.
    tag_source : str
        ``"read"``, ``"inferred"`` or ``"none"``.
    t_on_ns, t_off_ns : int
        Section bounds (first load on, platform empty or next cow's tag).
    t_start_ns, t_end_ns : int
        Chosen interval (the cow alone with four legs).
    stages : list[str]
        Stage labels of the subsections found (thesis §5.2: "1", "2", "1+1", "2+1", "1+2").
    crowded : bool
        Another cow shared the platform during the section.
    status : str
        ``"ok"``, ``"long"`` or ``"unweighable"``.
    reason : str
        Why the segmenter chose what it chose.
    rate_hz : float
        Sample rate of ``samples_kg``.
    samples_kg : list[float]
        Raw force samples of the chosen interval, kg.
    """

    SCHEMA: ClassVar[str] = "walkweigh.Crossing/1"
    scale: str
    index: int
    tag: str | None
    tag_source: str
    t_on_ns: int
    t_off_ns: int
    t_start_ns: int
    t_end_ns: int
    stages: list[str]
    crowded: bool
    status: str
    reason: str
    rate_hz: float
    samples_kg: list[float]


class Weight(Message, frozen=True, kw_only=True):
    """One body weight estimated for one crossing.

    ``t_ns`` is the end of the crossing section (``Crossing.t_ns``), so a weight is traced back
    to its crossing in the recording by ``(scale, crossing_index, t_ns)``.

    Attributes
    ----------
    crossing_index : int
        ``Crossing.index`` of the crossing weighed.
    tag : str or None
        Tag of the cow.
    weight_kg : float or None
        Body weight in kg; None when the crossing could not be weighed.
    uncertainty_kg : float or None
        Standard uncertainty of ``weight_kg`` in kg.
    status : str
        ``"ok"``, ``"low_confidence"``, ``"out_of_training_range"`` or ``"unweighable"``.
    method : str
        Estimator that produced the weight.
    crowded : bool
        The crossing was crowded.
    """

    SCHEMA: ClassVar[str] = "walkweigh.Weight/1"
    scale: str
    crossing_index: int
    tag: str | None
    weight_kg: float | None
    uncertainty_kg: float | None
    status: str
    method: str
    crowded: bool = False

    def as_record(self) -> dict[str, object]:
        """Return the fields that ``walkweigh process`` writes, one JSON object per crossing."""
        return weight_record(
            tag=self.tag,
            t_ns=self.t_ns,
            weight_kg=self.weight_kg,
            status=self.status,
            method=self.method,
            uncertainty_kg=self.uncertainty_kg,
        )


def weight_record(
    *,
    tag: str | None,
    t_ns: int,
    weight_kg: float | None,
    status: str,
    method: str,
    uncertainty_kg: float | None,
) -> dict[str, object]:
    """Build the public per-crossing record (the ``walkweigh process`` output contract).

    Fields: ``tag`` (string or null), ``t`` (end of the crossing, seconds since epoch),
    ``weight_kg`` (number or null), ``status``, ``method``, ``uncertainty_kg``.
    """

    def _num(x: float | None, digits: int) -> float | None:
        if x is None or not math.isfinite(x):
            return None
        return round(float(x), digits)

    return {
        "tag": tag,
        "t": round(t_ns / 1e9, 3),
        "weight_kg": _num(weight_kg, 2),
        "status": status,
        "method": method,
        "uncertainty_kg": _num(uncertainty_kg, 2),
    }


class DetectorTrace(Message, frozen=True, kw_only=True):
    """The segmenter's filtered force and transient-detector curve, for the viewer.

    Attributes
    ----------
    sample_t_ns : list[int]
        Time of each trace point, ns.
    filtered_kg : list[float or None]
        Zero-frequency (moving mean) filtered force, kg (thesis §5.1); None where undefined
        (the window not yet full, a gap).
    detector : list[float or None]
        Magnitude of the first non-zero DFT bin over the sliding window (thesis Fig. 5.4);
        None where undefined.
    transients_t_ns : list[int]
        Times of transients detected since the previous trace message.
    """

    SCHEMA: ClassVar[str] = "walkweigh.DetectorTrace/1"
    scale: str
    sample_t_ns: list[int]
    filtered_kg: list[float | None]
    detector: list[float | None]
    transients_t_ns: list[int] = []


class Health(Message, frozen=True, kw_only=True):
    """A service's periodic health report.

    Attributes
    ----------
    service : str
        ``acquire``, ``segment``, ``estimate`` or ``store``.
    state : str
        ``"ok"``, ``"degraded"`` (working, with counted rejections or a faulty input) or ``"down"``.
    detail : str
        One human-readable line on the state.
    counters : dict[str, int]
        Monotonic counters: messages in and out, rejections by reason, reconnects.
    """

    SCHEMA: ClassVar[str] = "walkweigh.Health/1"
    scale: str
    service: str
    state: str
    detail: str
    counters: dict[str, int] = {}


class ReferenceWeight(Message, frozen=True, kw_only=True):
    """Reply to a reference-weight query: the cow's weight known from earlier days.

    Attributes
    ----------
    tag : str
        The cow asked about.
    weight_kg : float or None
        Reference weight, None when the cow is unknown or has no weight yet.
    source : str
        ``"history"`` (recent weighings), ``"herd"`` (imported herd file) or ``"unknown"``.
    """

    SCHEMA: ClassVar[str] = "walkweigh.ReferenceWeight/1"
    tag: str
    weight_kg: float | None
    source: str


class CowDay(msgspec.Struct, frozen=True, kw_only=True):
    """One day of a cow's history: robust weight of that day's accepted passes.

    Attributes
    ----------
    day : str
        ISO date (``2026-12-14``), the farm's day.
    weight_kg : float
        Robust (median) weight of the day's passes flagged ``ok``, kg.
    passes : int
        Passes that day the history filter accepted.
    """

    day: str
    weight_kg: float
    passes: int


class CowAlert(msgspec.Struct, frozen=True, kw_only=True):
    """A weight loss over a window larger than allowed (``services.store.history``)."""

    start_day: str
    end_day: str
    start_kg: float
    end_kg: float
    loss_fraction: float


class CowHistory(Message, frozen=True, kw_only=True):
    """Reply to a cow-history query: daily weights, 7-day trend and loss alerts of one cow.

    Attributes
    ----------
    tag : str
        The cow asked about.
    passes, outliers : int
        Weighings of the cow with a weight, and how many the history filter flagged.
    latest_kg : float or None
        Latest daily weight, kg.
    trend_kg_per_day : float or None
        Robust slope of the daily weights over the last 7 days, kg/day (None: too few days).
    reference_kg : float or None
        Herd-file reference weight, kg.
    days : list[CowDay]
        Daily weights, oldest first.
    alerts : list[CowAlert]
        Loss episodes, oldest first.
    """

    SCHEMA: ClassVar[str] = "walkweigh.CowHistory/1"
    tag: str
    passes: int
    outliers: int
    latest_kg: float | None
    trend_kg_per_day: float | None
    reference_kg: float | None
    days: list[CowDay] = []
    alerts: list[CowAlert] = []


class CowLatest(msgspec.Struct, frozen=True, kw_only=True):
    """One line of the herd table: a cow's latest weight, trend and alert state."""

    tag: str
    last_pass_t_ns: int
    latest_kg: float | None
    latest_day: str
    trend_kg_per_day: float | None
    alert: CowAlert | None = None


class HerdLatest(Message, frozen=True, kw_only=True):
    """Reply to a herd query: every cow's latest weight (``cows`` sorted by tag)."""

    SCHEMA: ClassVar[str] = "walkweigh.HerdLatest/1"
    cows: list[CowLatest] = []


#: Parameter of the recorded-samples query: the end (exclusive) of the samples acquire published.
PUBLISHED_END = "published_end"


class Recorded(Message, frozen=True, kw_only=True):
    """Reply to a recorded-samples query: how far the store has recorded one scale's samples.

    Acquire asks it before it ends its session (``acquire.linger_s``): what only its cache
    holds would be lost with it. The query's parameter :data:`PUBLISHED_END` (acquire's
    ``first_index`` after its last batch) tells the store where the samples end, so it also asks
    for the ones after its last recorded batch, which no later batch would show missing.

    Attributes
    ----------
    scale : str
        Scale identifier.
    samples_end : int or None
        End (exclusive) of the sample indices recorded (``first_index`` + samples of the
        furthest batch); ``None`` when none of this scale's samples has been recorded.
    samples_missing : int
        Samples below ``samples_end`` not recorded and still asked for (holes not settled).
    """

    SCHEMA: ClassVar[str] = "walkweigh.Recorded/1"
    scale: str
    samples_end: int | None = None
    samples_missing: int = 0


MESSAGE_TYPES: tuple[type[Message], ...] = (
    SampleBatch,
    TagRead,
    Crossing,
    Weight,
    DetectorTrace,
    Health,
    ReferenceWeight,
    CowHistory,
    HerdLatest,
    Recorded,
)
BY_SCHEMA: dict[str, type[Message]] = {t.SCHEMA: t for t in MESSAGE_TYPES}

_ENCODER = msgspec.json.Encoder()
_DECODERS: dict[type[Message], msgspec.json.Decoder] = {
    t: msgspec.json.Decoder(t) for t in MESSAGE_TYPES
}


def encode(msg: Message) -> bytes:
    """Serialise a message to its JSON bytes (the bus payload and the MCAP message data)."""
    return _ENCODER.encode(msg)


def decode(kind: type[Message], data: bytes | bytearray | memoryview) -> Message:
    """Parse JSON bytes into a message of type ``kind``.

    Raises
    ------
    msgspec.ValidationError, msgspec.DecodeError
        When the bytes are not a valid ``kind`` (wrong schema, missing field, bad JSON).
    """
    return _DECODERS[kind].decode(data)


def schema_json(kind: type[Message]) -> bytes:
    """JSON Schema of a message type, as registered in MCAP files (encoding ``jsonschema``)."""
    schema = msgspec.json.schema(kind)
    schema["title"] = kind.SCHEMA
    return msgspec.json.encode(schema)
