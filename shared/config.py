"""Configuration: one TOML file, layered with environment variables and command-line flags.

Settings are parsed once at start-up into frozen dataclasses. Layers, lowest first:

1. the defaults below;
2. the TOML file (``--config FILE``, or ``$WALKWEIGH_CONFIG``), sections ``[bus]``, ``[acquire]``,
   ``[segment]``, ``[estimate]``, ``[store]`` and top-level ``log_level``;
3. environment variables ``WALKWEIGH_<SECTION>_<KEY>`` (e.g. ``WALKWEIGH_BUS_FARM=hof``);
4. command-line flags, including the generic ``--cfg section.key=value``.

Every key is documented on its dataclass field. The environment is read by the CLI and handed
in as a mapping, never read at import.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

DEFAULT_HUB_ENDPOINT = "tcp/127.0.0.1:7447"


@dataclass(frozen=True)
class BusSettings:
    """Zenoh bus settings.

    Attributes
    ----------
    farm, scale : str
        Namespace of every key (``walkweigh/<farm>/<scale>/...``).
    mode : str
        Zenoh session mode: ``peer`` (default), ``client`` or ``router``.
    connect : tuple[str, ...]
        Endpoints to connect to (the hub of ``walkweigh up`` or a ``zenohd`` router).
    listen : tuple[str, ...]
        Endpoints to listen on; loopback only by default (port 0: any free port).
    multicast_scouting : bool
        Multicast discovery; off by default so nothing leaves the machine unasked.
    zenoh_config : str
        A Zenoh JSON5 configuration file to start from (access control, TLS details, ...);
        the settings above are applied on top of it.
    connect_timeout_s : float
        How long opening a session waits for its connect endpoints; negative: for ever (a
        service waits for its router). A client that cannot connect in time fails to open.
    tls_root_ca, tls_cert, tls_key : str
        PEM files for TLS links (``tls/`` endpoints): the CA that signs every node's
        certificate, and this node's certificate and key. With a certificate, links are mutual
        TLS: a node without a certificate signed by the CA can neither publish nor subscribe.
    """

    farm: str = "demo"
    scale: str = "scale1"
    mode: str = "peer"
    connect: tuple[str, ...] = (DEFAULT_HUB_ENDPOINT,)
    listen: tuple[str, ...] = ("tcp/127.0.0.1:0",)
    multicast_scouting: bool = False
    zenoh_config: str = ""
    connect_timeout_s: float = -1.0
    tls_root_ca: str = ""
    tls_cert: str = ""
    tls_key: str = ""

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client", "router"):
            raise ValueError(f"bus.mode must be peer, client or router, not {self.mode!r}")
        for ep in (*self.connect, *self.listen):
            if "/" not in ep:
                raise ValueError(f"bus endpoint {ep!r} must look like tcp/127.0.0.1:7447")


@dataclass(frozen=True)
class AcquireSettings:
    """Acquisition settings.

    Attributes
    ----------
    source : str
        ``sim`` (the built-in crossing simulator), ``serial`` (``scale_url``/``rfid_url``) or
        ``replay`` (``replay_file``).
    speed : float
        Playback speed of the simulator or a replay, as a multiple of real time (> 0).
    batch_samples : int
        Samples per published batch (latency vs. message rate).
    sim_seed : int
        Seed of the simulated scale.
    sim_cows : int
        Cows per simulated milking group.
    sim_groups : int
        Milking groups to simulate; 0: forever.
    sim_rate_hz : float
        Sample rate of the simulated scale.
    scale_url, scale_format : str
        pyserial URL of the weighing indicator and its frame format (``line``, ``ad``, ``sma``,
        ``toledo``, ``rinstrum``).
    scale_baud : int
        Baud rate of the indicator.
    rfid_url : str
        pyserial URL of the RFID reader; empty: no reader.
    rfid_baud : int
        Baud rate of the reader.
    tag_window_s : float
        Repeated reads of one tag within this window are folded into one.
    replay_file : str
        MCAP recording to publish again (source ``replay``).
    linger_s : float
        When the source ends, acquire waits up to this long, s, for a store that was seen during
        the session to confirm it recorded every sample published (a store restarting then fetches
        them from acquire's cache, which ends with the process); 0: do not wait.
    """

    source: str = "sim"
    speed: float = 1.0
    batch_samples: int = 20
    sim_seed: int = 0
    sim_cows: int = 12
    sim_groups: int = 0
    sim_rate_hz: float = 100.0
    scale_url: str = ""
    scale_format: str = "line"
    scale_baud: int = 9600
    rfid_url: str = ""
    rfid_baud: int = 9600
    tag_window_s: float = 2.0
    replay_file: str = ""
    linger_s: float = 60.0

    def __post_init__(self) -> None:
        if self.source not in ("sim", "serial", "replay"):
            raise ValueError(f"acquire.source must be sim, serial or replay, not {self.source!r}")
        if not self.speed > 0:
            raise ValueError(f"acquire.speed must be > 0, not {self.speed}")
        if self.batch_samples < 1:
            raise ValueError(f"acquire.batch_samples must be >= 1, not {self.batch_samples}")
        if self.sim_cows < 1 or self.sim_groups < 0:
            raise ValueError("acquire.sim_cows must be >= 1 and acquire.sim_groups >= 0")
        if not (math.isfinite(self.linger_s) and self.linger_s >= 0):
            raise ValueError(f"acquire.linger_s must be finite and >= 0, not {self.linger_s}")


@dataclass(frozen=True)
class SegmentSettings:
    """Segmentation settings (thesis chapter 5).

    Attributes
    ----------
    min_alone_s : float
        Shortest interval accepted as one cow alone with four legs (thesis: 1 s).
    long_crossing_s : float
        Beyond this the cow stood still: plain averaging (thesis §7.3: 5 s).
    reference_timeout_s : float
        How long to wait for store's answer to a reference-weight query.
    weight_tol_rel : float
        A stretch is her "2" only if it weighs within this fraction of her reference weight.
    crowd_tol_rel : float
        With another cow on the platform, the published stretch must weigh within this fraction
        of her reference. Both assume references within a few per cent (recent weighings, as
        store gives them); loosen them for an old herd file.
    max_bridge_s : float
        A hole in the samples (lost frames, NaN) up to this long is filled by a straight line
        instead of ending the crossing, s, >= 0 (0: never).
    keep_learned : bool
        The segment service keeps what it learned of the scale (where the antenna reads, how
        a lone cow's load swings) in ``<store.data_dir>/segmenter-<farm>-<scale>.json`` and
        starts from it after a restart.
    weigh_unread : bool
        A cow whose tag read was missed, seen in the load inside a read cow's section (she
        led that cow onto the platform, or followed her off it), is weighed as a crossing of
        her own with no tag.
    """

    min_alone_s: float = 1.0
    long_crossing_s: float = 5.0
    reference_timeout_s: float = 0.5
    weight_tol_rel: float = 0.1
    crowd_tol_rel: float = 0.08
    max_bridge_s: float = 0.1
    keep_learned: bool = True
    weigh_unread: bool = True

    def __post_init__(self) -> None:
        for name in ("weight_tol_rel", "crowd_tol_rel"):
            v = getattr(self, name)
            if not 0 < v <= 1:
                raise ValueError(f"segment.{name} must be in (0, 1], not {v}")
        if not 0 <= self.max_bridge_s <= 1:
            raise ValueError(f"segment.max_bridge_s must be in [0, 1] s, not {self.max_bridge_s}")


@dataclass(frozen=True)
class EstimateSettings:
    """Estimation settings (thesis chapter 6).

    Attributes
    ----------
    method : str
        Estimator name; ``default`` picks the one chosen by measurement.
    models_dir : str
        Folder of trained model files (``walkweigh train --out``); empty: the shipped ones.
    """

    method: str = "default"
    models_dir: str = ""


@dataclass(frozen=True)
class StoreSettings:
    """Recording and database settings.

    Attributes
    ----------
    data_dir : str
        Folder of recordings and the database (``walkweigh up --data-dir``).
    database : str
        SQLite file path or ``postgresql://`` URL; empty: ``<data_dir>/walkweigh.sqlite``.
    rotate_s : float
        Start a new MCAP file after this many seconds.
    rotate_mb : float
        Start a new MCAP file after this many MB.
    flush_s : float
        Close the open MCAP chunk at least this often, bounding what a crash loses.
    all_scales : bool
        Record every scale of the farm (one store for many scales; files per scale), not only
        ``bus.scale``.
    """

    data_dir: str = "walkweigh-data"
    database: str = ""
    rotate_s: float = 3600.0
    rotate_mb: float = 512.0
    flush_s: float = 1.0
    all_scales: bool = False

    def database_path(self) -> str:
        """The database actually used."""
        return self.database or str(Path(self.data_dir) / "walkweigh.sqlite")


@dataclass(frozen=True)
class Settings:
    """All of walkweigh's settings."""

    bus: BusSettings = field(default_factory=BusSettings)
    acquire: AcquireSettings = field(default_factory=AcquireSettings)
    segment: SegmentSettings = field(default_factory=SegmentSettings)
    estimate: EstimateSettings = field(default_factory=EstimateSettings)
    store: StoreSettings = field(default_factory=StoreSettings)
    log_level: str = "info"


SECTIONS = ("bus", "acquire", "segment", "estimate", "store")
#: Tables of the file that other code owns: ``[calibration]`` is written by
#: ``walkweigh calibrate`` and read by acquire (``services/acquire/calibration.py``).
FOREIGN_TABLES = ("calibration",)


def _coerce(value: Any, hint: Any, where: str) -> Any:
    origin = typing.get_origin(hint)
    if origin is tuple:
        if isinstance(value, str):
            value = [v.strip() for v in value.split(",") if v.strip()]
        if not isinstance(value, list | tuple):
            raise ValueError(f"{where} must be a list, not {value!r}")
        return tuple(str(v) for v in value)
    if hint is bool:
        if isinstance(value, bool):
            return value
        text = str(value).strip().lower()
        if text in ("1", "true", "yes", "on"):
            return True
        if text in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"{where} must be true or false, not {value!r}")
    if hint in (int, float):
        if isinstance(value, bool):
            raise ValueError(f"{where} must be a number, not {value!r}")
        try:
            return hint(value)
        except (TypeError, ValueError):
            raise ValueError(f"{where} must be {hint.__name__}, not {value!r}") from None
    if hint is str:
        if not isinstance(value, str | int | float):
            raise ValueError(f"{where} must be a string, not {value!r}")
        return str(value)
    if isinstance(hint, types.UnionType):
        return value
    raise ValueError(f"{where}: unsupported setting type {hint!r}")


def _section_types() -> dict[str, type]:
    hints = typing.get_type_hints(Settings)
    return {name: hints[name] for name in SECTIONS}


def _apply(settings: Settings, overrides: Mapping[str, Mapping[str, Any]], origin: str) -> Settings:
    sections = _section_types()
    changes: dict[str, Any] = {}
    for section, values in overrides.items():
        if section in FOREIGN_TABLES:
            continue
        if section == "log_level":
            changes["log_level"] = _coerce(values, str, f"{origin}: log_level")
            continue
        if section not in sections:
            raise ValueError(f"{origin}: unknown section [{section}] (known: {', '.join(SECTIONS)})")
        cls = sections[section]
        hints = typing.get_type_hints(cls)
        current = changes.get(section, getattr(settings, section))
        fields: dict[str, Any] = {}
        for key, value in values.items():
            if key not in hints:
                known = ", ".join(f.name for f in dataclasses.fields(cls))
                raise ValueError(f"{origin}: unknown key {section}.{key} (known: {known})")
            fields[key] = _coerce(value, hints[key], f"{origin}: {section}.{key}")
        changes[section] = dataclasses.replace(current, **fields)
    return dataclasses.replace(settings, **changes)


def parse_overrides(items: list[str], origin: str = "--cfg") -> dict[str, dict[str, str]]:
    """Parse ``section.key=value`` strings into a nested mapping."""
    out: dict[str, dict[str, str]] = {}
    for item in items:
        name, sep, value = item.partition("=")
        section, dot, key = name.strip().partition(".")
        if not sep or not dot or not key:
            raise ValueError(f"{origin} {item!r}: expected section.key=value, e.g. bus.farm=hof")
        out.setdefault(section, {})[key] = value
    return out


def env_overrides(environ: Mapping[str, str]) -> dict[str, dict[str, str]]:
    """Collect ``WALKWEIGH_<SECTION>_<KEY>`` variables into a nested mapping."""
    out: dict[str, dict[str, str]] = {}
    for name, value in environ.items():
        if not name.startswith("WALKWEIGH_") or name == "WALKWEIGH_CONFIG":
            continue
        rest = name[len("WALKWEIGH_"):].lower()
        for section in SECTIONS:
            if rest.startswith(section + "_"):
                out.setdefault(section, {})[rest[len(section) + 1:]] = value
                break
    return out


def load_settings(
    path: str | Path | None = None,
    environ: Mapping[str, str] | None = None,
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
) -> Settings:
    """Build the settings from defaults, a TOML file, the environment and explicit overrides.

    Parameters
    ----------
    path : str or Path, optional
        TOML configuration file; None: ``environ["WALKWEIGH_CONFIG"]`` if set, else none.
    environ : mapping, optional
        Environment variables (the CLI passes ``os.environ``).
    overrides : mapping, optional
        ``{section: {key: value}}`` from command-line flags; applied last.

    Raises
    ------
    ValueError
        An unknown section or key, a value of the wrong type, or a missing or invalid file.
    """
    environ = environ or {}
    settings = Settings()
    path = path or environ.get("WALKWEIGH_CONFIG") or None
    if path:
        p = Path(path)
        if not p.is_file():
            raise ValueError(f"configuration file {p} does not exist")
        try:
            data = tomllib.loads(p.read_text())
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"configuration file {p}: {exc}") from None
        settings = _apply(settings, data, str(p))
    settings = _apply(settings, env_overrides(environ), "environment")
    if overrides:
        settings = _apply(settings, overrides, "command line")
    return settings


def settings_as_dict(settings: Settings) -> dict[str, Any]:
    """The settings as plain data (for logs and the TOML example in the README)."""
    return dataclasses.asdict(settings)
