"""Every Zenoh key expression walkweigh uses, with its producer, consumers and message type.

The topology is data: this table is the one place a key is spelled. Keys are namespaced
``walkweigh/<farm>/<scale>/...`` so one router tree carries many farms and scales; herd
queries are per farm. Rerun entity paths mirror the key names (``shared/viz.py``).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from shared import messages as m


class Kind(Enum):
    """How a key is used on the bus."""

    PUBLICATION = "publication"
    QUERY = "query"


@dataclass(frozen=True)
class Key:
    """One key expression of the topology.

    Attributes
    ----------
    name : str
        Short name used in code (``KEYS["samples"]``).
    pattern : str
        Key expression with ``{farm}``, ``{scale}``, ``{service}``, ``{tag}`` placeholders.
    kind : Kind
        Publication (put/subscribe) or query (get/queryable).
    producer : str
        The service that publishes it (or, for a query, answers it).
    consumers : tuple[str, ...]
        The services or commands that subscribe to it (or ask it).
    message : type[m.Message]
        Payload type (for a query: the reply type).
    """

    name: str
    pattern: str
    kind: Kind
    producer: str
    consumers: tuple[str, ...]
    message: type[m.Message]

    def expr(self, farm: str, scale: str = "", **fields: str) -> str:
        """The concrete key expression for a farm (and scale, service, tag).

        ``"*"`` for the scale (or service, tag) stands for any: a subscriber or queryable of many.
        """
        _check_chunk("farm", farm)
        if "{scale}" in self.pattern and scale != "*":
            _check_chunk("scale", scale)
        for name, value in fields.items():
            if value != "*":
                _check_chunk(name, value)
        return self.pattern.format(farm=farm, scale=scale, **fields)


def _check_chunk(name: str, value: str) -> None:
    if not value or any(c in value for c in "/*$?#"):
        raise ValueError(
            f"{name} {value!r} is not a valid key chunk: it must be non-empty and contain none of / * $ ? #"
        )


TOPOLOGY: tuple[Key, ...] = (
    Key("samples", "walkweigh/{farm}/{scale}/raw/samples", Kind.PUBLICATION, "acquire",
        ("segment", "store", "view"), m.SampleBatch),
    Key("tags", "walkweigh/{farm}/{scale}/raw/tags", Kind.PUBLICATION, "acquire",
        ("segment", "store", "view"), m.TagRead),
    Key("crossings", "walkweigh/{farm}/{scale}/crossings", Kind.PUBLICATION, "segment",
        ("estimate", "store", "view"), m.Crossing),
    Key("trace", "walkweigh/{farm}/{scale}/trace/detector", Kind.PUBLICATION, "segment",
        ("store", "view"), m.DetectorTrace),
    Key("weights", "walkweigh/{farm}/{scale}/weights", Kind.PUBLICATION, "estimate",
        ("store", "view", "up"), m.Weight),
    Key("health", "walkweigh/{farm}/{scale}/health/{service}", Kind.PUBLICATION, "*",
        ("store", "view", "up"), m.Health),
    Key("reference", "walkweigh/{farm}/herd/reference/{tag}", Kind.QUERY, "store",
        ("segment",), m.ReferenceWeight),
    Key("cow_history", "walkweigh/{farm}/herd/history/{tag}", Kind.QUERY, "store",
        ("view",), m.CowHistory),
    Key("herd_latest", "walkweigh/{farm}/herd/latest", Kind.QUERY, "store",
        ("view",), m.HerdLatest),
    Key("recorded", "walkweigh/{farm}/{scale}/store/recorded", Kind.QUERY, "store",
        ("acquire",), m.Recorded),
)

KEYS: dict[str, Key] = {k.name: k for k in TOPOLOGY}

SERVICES = ("acquire", "segment", "estimate", "store")


def scale_prefix(farm: str, scale: str) -> str:
    """Key expression matching every publication of one scale (what store records)."""
    _check_chunk("farm", farm)
    _check_chunk("scale", scale)
    return f"walkweigh/{farm}/{scale}/**"


def farm_prefix(farm: str) -> str:
    """Key expression matching every publication of every scale of a farm (a store of many)."""
    _check_chunk("farm", farm)
    return f"walkweigh/{farm}/*/**"


def key_for_topic(topic: str) -> Key | None:
    """The topology entry a concrete key expression (an MCAP topic) belongs to, if any."""
    parts = topic.split("/")
    for key in TOPOLOGY:
        pat = key.pattern.split("/")
        if len(pat) == len(parts) and all(
            p.startswith("{") or p == q for p, q in zip(pat, parts, strict=True)
        ):
            return key
    return None
