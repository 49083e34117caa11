"""BagRecorder: a Drake system that writes what it is wired to into a ROS 2 bag (rosbag2,
MCAP storage) while the simulation runs, with rosbags (pure Python, no ROS install).

Each stream is input ports, a topic and a periodic publish event at its producer's own update
times (same period and offset, so the recorder adds no event times and does not change the
run). A publish sees the state before the updates at its instant, so a producer's newest sample
is recorded one period after it was made; each topic writes a message only when its stamp is
newer than the topic's last one (a held sample is written once). What goes on which topic is
``lbdrake/io/stages.py``'s; the message conversions are ``lbdrake/io/ros_messages.py``'s."""

from __future__ import annotations

import dataclasses as dc
import os
from collections.abc import Callable
from pathlib import Path

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer

from lbdrake.errors import ScenarioError
from lbdrake.io.ros_messages import LocalOrigin, serialize

# rosbag2's metadata version rosbags writes (9: Jazzy's; Humble's ros2 bag reads it since 0.15.x).
BAG_VERSION = 9
# /tf_static is latched in ROS: a late subscriber (a player's) still gets the static frames.
LATCHED = Qos(
    QosHistory.KEEP_LAST,
    1,
    QosReliability.RELIABLE,
    QosDurability.TRANSIENT_LOCAL,
    QosTime(0, 0),
    QosTime(0, 0),
    QosLiveliness.AUTOMATIC,
    QosTime(0, 0),
    False,
)

# metadata.yaml custom_data key of the world origin: "lat_deg lon_deg alt_m".
ORIGIN_KEY = "lbdrake.origin_lat_lon_alt"


@dc.dataclass
class BagConfig:
    """Where the bag goes and what it holds."""

    path: str = ""  # the bag's folder (metadata.yaml + one .mcap); must not exist yet
    origin: LocalOrigin = dc.field(default_factory=LocalOrigin)  # world origin on WGS 84 (NavSatFix)
    images: bool = True  # camera images (the bulk of a bag: ~0.9 MB a 640 x 480 frame)

    def validate(self, flag: str = "--bag") -> None:
        """The bag folder can be created and written: checked before a run, nothing created."""
        p = Path(self.path).absolute()
        if not self.path:
            raise ScenarioError(f"{flag}: no bag folder given")
        if p.exists():
            raise ScenarioError(f"{flag}: '{p}' exists already (a bag is written into a new folder)")
        existing = next(q for q in p.parents if q.exists())
        if not existing.is_dir():
            raise ScenarioError(f"{flag}: '{p}' cannot be created: '{existing}' is a file, not a folder")
        if not os.access(existing, os.W_OK | os.X_OK):
            raise ScenarioError(f"{flag}: '{p}' is not writable (no write permission in '{existing}')")


class BagWriter:
    """A rosbag2 (MCAP) being written: one connection per topic, registered before it opens;
    a message goes in only when its stamp is newer than its topic's last (log time = stamp)."""

    def __init__(self, path: Path, custom_data: dict | None = None):
        self.path = Path(path)
        self._custom = dict(custom_data or {})
        self._topics: dict[str, tuple[str, bool]] = {}  # topic -> (msgtype, latched)
        self._connections: dict = {}
        self._last: dict[str, float] = {}
        self._writer: Writer | None = None
        self.counts: dict[str, int] = {}
        self.closed = False

    def add_topic(self, topic: str, msgtype: str, latched: bool = False) -> None:
        if topic in self._topics:
            raise ValueError(f"topic {topic} is recorded twice")
        self._topics[topic] = (msgtype, latched)

    @property
    def is_open(self) -> bool:
        return self._writer is not None

    def open(self) -> None:
        from lbdrake.io.ros_messages import TYPESTORE

        if self._writer is not None or self.closed:
            return
        writer = Writer(self.path, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
        writer.open()
        for key, value in self._custom.items():
            writer.set_custom_data(key, value)
        for topic, (msgtype, latched) in self._topics.items():
            self._connections[topic] = writer.add_connection(
                topic, msgtype, typestore=TYPESTORE, offered_qos_profiles=[LATCHED] if latched else []
            )
            self.counts[topic] = 0
        self._writer = writer

    def is_new(self, topic: str, stamp: float) -> bool:
        return self._writer is not None and stamp > self._last.get(topic, -float("inf"))

    def write(self, topic: str, stamp: float, msg) -> None:
        if not self.is_new(topic, stamp) or self._writer is None:
            return
        self._writer.write(self._connections[topic], int(round(stamp * 1e9)), serialize(msg))
        self._last[topic] = stamp
        self.counts[topic] += 1

    def close(self) -> None:
        """Writes the index and metadata.yaml; idempotent."""
        if self._writer is not None:
            self._writer.close()
        self._writer, self.closed = None, True


@dc.dataclass(frozen=True)
class _Stream:
    topic: str
    ports: tuple  # the InputPorts it reads
    stamp: Callable  # (values, t) -> stamp (s) or None: nothing to record
    convert: Callable  # (values, stamp) -> message


class BagRecorder(LeafSystem):
    """Writes its streams into a rosbag2 (MCAP) at ``config.path``. Input ports: one per value a
    stream reads (named by the stream's topic, or shared by name). The bag opens at
    initialization (static messages written then) and is closed by ``close()``: call it when the
    run ends, however it ends."""

    def __init__(self, config: BagConfig, name: str = "bag_recorder"):
        super().__init__()
        self.set_name(name)
        self._config = config
        o = config.origin
        # The world's geodetic origin travels with the bag (metadata.yaml custom_data): a reader
        # turns NavSatFix back into world metres with it.
        self._writer = BagWriter(Path(config.path), {ORIGIN_KEY: f"{o.lat_deg!r} {o.lon_deg!r} {o.alt_m!r}"})
        self._static: list[tuple[str, float, object]] = []
        self._after_close: list[Callable[[Path], None]] = []
        self.DeclareInitializationPublishEvent(self._on_initialize)

    @property
    def config(self) -> BagConfig:
        return self._config

    @property
    def path(self) -> Path:
        return self._writer.path

    @property
    def counts(self) -> dict[str, int]:
        return dict(self._writer.counts)

    def input(self, name: str, model):
        """The input port ``name``, declared on first use: ``model`` an int (a vector port of
        that size) or an AbstractValue."""
        if self.HasInputPort(name):
            return self.GetInputPort(name)
        if isinstance(model, int):
            return self.DeclareVectorInputPort(name, model)
        return self.DeclareAbstractInputPort(name, model)

    def add_stream(
        self,
        topic: str,
        msgtype: str,
        inputs: dict,
        period_s: float,
        offset_s: float,
        stamp: Callable,
        convert: Callable,
    ) -> None:
        """A topic written from ``inputs`` {port name: model} at t = offset_s + k period_s:
        ``stamp(values, t)`` says the stamp of what the ports hold (None: nothing yet) and
        ``convert(values, stamp)`` makes the message, only for a stamp newer than the last."""
        self._writer.add_topic(topic, msgtype)
        stream = _Stream(topic, tuple(self.input(n, m) for n, m in inputs.items()), stamp, convert)
        self.DeclarePeriodicPublishEvent(period_s, offset_s, lambda context: self._publish(stream, context))

    def add_static(self, topic: str, msgtype: str, messages: list, latched: bool = True) -> None:
        """Messages [(stamp, message)] written once, when the bag opens."""
        self._writer.add_topic(topic, msgtype, latched)
        self._static += [(topic, s, m) for s, m in messages]

    def after_close(self, write: Callable[[Path], None]) -> None:
        """``write(bag_path)`` runs once the bag is closed (files that go with it)."""
        self._after_close.append(write)

    def _on_initialize(self, context) -> None:
        self._writer.open()
        for topic, stamp, msg in self._static:
            self._writer.write(topic, stamp, msg)

    def _publish(self, stream: _Stream, context) -> None:
        if not self._writer.is_open:
            return
        values = [p.Eval(context) for p in stream.ports]
        stamp = stream.stamp(values, context.get_time())
        if stamp is not None and self._writer.is_new(stream.topic, stamp):
            self._writer.write(stream.topic, stamp, stream.convert(values, stamp))

    def close(self) -> Path | None:
        """Closes the bag (its index and metadata) and writes what goes with it; returns its path,
        or None when it was never opened (the run did not start). Idempotent."""
        if not self._writer.is_open:
            return None if not self.path.exists() else self.path
        self._writer.close()
        for write in self._after_close:
            write(self.path)
        return self.path


def abstract(value) -> AbstractValue:
    return AbstractValue.Make(value)
