"""What a log's start builds from its field list alone: :func:`sink_layout`, once a process.

A :class:`~ftsmc.io.McapSink` plans its topics, schemas and channels, their records, its row
encoder and its C chunk builder from the fields it logs, whether they are a cart-pole's and a
few options. None of it depends on the run, so a process that logs run after run with the same
fields (a sweep with logs, the bench's logged runs, a lab's session) builds it once: it was
0.6 ms of a log's 1.2 ms start here, 1 % of a 20 s swing-up's closed loop. Each sink gets its
own encoder and builder (:meth:`~ftsmc.io.mcap_rows.RowEncoder.twin`,
:meth:`~ftsmc.io.chunk_builder.ChunkBuilder.twin`): they hold buffers a sink reuses, and two
sinks may write from two threads at once. What is shared is never written to after it is built.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from mcap.records import Channel, Schema

from .cdr import SCHEMAS, named_values_schema
from .chunk_builder import ChunkBuilder, chunk_builder
from .mcap_rows import RowEncoder, record_bytes
from .topics import (
    CONTROLLER_STATE_SCHEMA,
    CONTROLLER_STATE_TOPIC,
    EVENTS_TOPIC,
    METRICS_TOPIC,
    ROBOT_DESCRIPTION_TOPIC,
    TF_TOPIC,
    JointStateTopic,
    plan_topics,
    qos_profile_yaml,
    ros_field_names,
)
from .urdf import cart_pole_urdf

__all__ = ["SinkLayout", "sink_layout", "urdf_of"]


@dataclass(frozen=True)
class SinkLayout:
    """The parts of a log fixed by its fields (module docstring); read-only, shared."""

    topics: tuple[JointStateTopic, ...]
    #: by schema name, in the order of their ids
    schemas: Mapping[str, Schema]
    #: by topic, in the order of their ids
    channels: Mapping[str, Channel]
    #: every schema's and channel's record, each schema before its first channel: what the
    #: first chunk and every DEFINITIONS_EVERY_CHUNKS-th chunk of rows start with
    definitions: bytes
    #: the prototype of each sink's encoder and builder (or why there is no builder)
    encoder: RowEncoder
    builder: ChunkBuilder | str

    def sink_encoder(self) -> RowEncoder:
        """A row encoder of this layout for one sink (its own buffers)."""
        return self.encoder.twin()

    def sink_builder(self) -> ChunkBuilder | str:
        """A C chunk builder for one sink (its own buffers), or why there is none."""
        return self.builder if isinstance(self.builder, str) else self.builder.twin()


def sink_layout(fields: Sequence[str], cart: bool, pivot_offset_m: Sequence[float] | None,
                named_state: bool, compression: str, chunk_crc: bool,
                native_chunks: bool) -> SinkLayout:
    """The layout of a log of ``fields`` (``cart``: with the cart-pole topics and ``/tf``,
    whose hinge sits at ``pivot_offset_m`` in the cart frame; ``named_state``: with
    ``/controller/state``), its chunks compressed with ``compression``, with their CRC-32
    where ``chunk_crc``, and built in C where ``native_chunks`` and a compiler allow. Raises
    what :func:`~ftsmc.io.topics.plan_topics` raises for a bad field list (never kept)."""
    pivot = tuple(float(v) for v in pivot_offset_m) if cart else None
    return _layout(tuple(fields), bool(cart), pivot, bool(named_state), compression,
                   bool(chunk_crc), bool(native_chunks))


@functools.lru_cache(maxsize=16)
def _layout(fields: tuple[str, ...], cart: bool, pivot: tuple[float, ...] | None,
            named_state: bool, compression: str, chunk_crc: bool,
            native_chunks: bool) -> SinkLayout:
    topics = tuple(plan_topics(fields))
    planned = [(t.topic, "sensor_msgs/msg/JointState") for t in topics]
    if cart:
        planned = [(ROBOT_DESCRIPTION_TOPIC, "std_msgs/msg/String"), *planned[:1],
                   (TF_TOPIC, "tf2_msgs/msg/TFMessage"), *planned[1:]]
    if named_state:
        planned.append((CONTROLLER_STATE_TOPIC, CONTROLLER_STATE_SCHEMA))
    planned += [(EVENTS_TOPIC, "rcl_interfaces/msg/Log"), (METRICS_TOPIC, "std_msgs/msg/String")]
    schemas: dict[str, Schema] = {}
    channels: dict[str, Channel] = {}
    definitions: list[bytes] = []
    for topic, schema_name in planned:
        schema = schemas.get(schema_name)
        if schema is None:
            text = named_values_schema(ros_field_names(fields[1:])) \
                if schema_name == CONTROLLER_STATE_SCHEMA else SCHEMAS[schema_name]
            schema = Schema(id=len(schemas) + 1, data=text.encode(), encoding="ros2msg",
                            name=schema_name)
            schemas[schema_name] = schema
            definitions.append(record_bytes(schema))
        qos = qos_profile_yaml(latched=topic == ROBOT_DESCRIPTION_TOPIC)
        channel = Channel(len(channels) + 1, topic, "cdr", {"offered_qos_profiles": qos},
                          schema.id)
        channels[topic] = channel
        definitions.append(record_bytes(channel))
    encoder = RowEncoder(fields, topics, {t: c.id for t, c in channels.items()}, pivot,
                         state_topic=CONTROLLER_STATE_TOPIC if named_state else None)
    builder = chunk_builder(encoder, compression, chunk_crc) if native_chunks \
        else "native_chunks=False"
    return SinkLayout(topics, schemas, channels, b"".join(definitions), encoder, builder)


def urdf_of(geometry) -> str:
    """:func:`~ftsmc.io.urdf.cart_pole_urdf` of ``geometry``, kept for the next log of the same
    geometry (50 us each here); a geometry that cannot be a key (a list in it) is built each
    time."""
    try:
        return _urdf(geometry)
    except TypeError:
        return cart_pole_urdf(geometry)


@functools.lru_cache(maxsize=16)
def _urdf(geometry) -> str:
    return cart_pole_urdf(geometry)
