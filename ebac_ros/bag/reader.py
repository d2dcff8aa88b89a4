"""
Fast reading of MCAP bags and vectorised decoding of the package's message types.

Reading: :func:`scan` walks the data section record by record (decompressing each chunk once,
struct-unpacking the message records in a tight loop). It needs no summary, so the same code
reads a finished bag, a bag whose recorder was killed (no summary, maybe a partial last chunk)
and serves :mod:`ebac_ros.bag.recover`. A finished file's summary is read with the ``mcap``
library (:func:`summary`); :func:`iter_raw`, :func:`read_raw` and :func:`topic_types` use the
summary when present and the sequential scan otherwise.

Decoding: the analysis reads many ``sensor_msgs/JointState`` messages of one layout (same
names, same array lengths). :func:`decode_joint_states` groups messages by byte length, checks
the layout-defining bytes of each group against its first message, and reads stamps and
float64 arrays for the whole group with numpy at offsets computed once (CDR aligns relative to
the byte after the 4-byte encapsulation header); messages of another layout take a per-message
struct parser. Padding bytes are never compared: Fast DDS leaves them uninitialised.

No rclpy import; only numpy, mcap, zstandard/lz4 and (for parameter events) rosbags.
"""

from dataclasses import dataclass, field
import mmap
from pathlib import Path
import struct
from typing import Any, Callable, Dict, Iterable, Iterator, List, Optional, Sequence, Tuple, Union
import zlib

from ebac_ros.core.errors import EbacValueError
import numpy as np

MAGIC = b'\x89MCAP0\r\n'

OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_METADATA = 0x0C
OP_DATA_END = 0x0F

_U16 = struct.Struct('<H')
_U32 = struct.Struct('<I')
_U64 = struct.Struct('<Q')
_RECORD_HEAD = struct.Struct('<BQ')
_MESSAGE_HEAD = struct.Struct('<HIQQ')
_CHUNK_HEAD = struct.Struct('<QQQI')

PathLike = Union[str, Path]


# ---------------------------------------------------------------------------- records
@dataclass(frozen=True)
class SchemaInfo:
    """An MCAP Schema record."""

    schema_id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class ChannelInfo:
    """An MCAP Channel record."""

    channel_id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: Dict[str, str]


@dataclass
class ScanResult:
    """
    What a sequential read of an MCAP data section found.

    ``messages`` holds (channel_id, sequence, log_time_ns, publish_time_ns, data) in file
    order. ``complete`` is True when the data section ended properly (DataEnd record);
    ``dropped_chunks`` counts chunks that were cut off or failed their CRC, and
    ``valid_bytes`` is the offset up to which the records were complete.
    """

    profile: str = ''
    library: str = ''
    schemas: Dict[int, SchemaInfo] = field(default_factory=dict)
    channels: Dict[int, ChannelInfo] = field(default_factory=dict)
    metadata: List[Tuple[str, Dict[str, str]]] = field(default_factory=list)
    messages: List[Tuple[int, int, int, int, bytes]] = field(default_factory=list)
    complete_chunks: int = 0
    dropped_chunks: int = 0
    complete: bool = False
    valid_bytes: int = 0


def _string(buf: Any, pos: int) -> Tuple[str, int]:
    (length,) = _U32.unpack_from(buf, pos)
    pos += 4
    end = pos + length
    if end > len(buf):
        raise struct.error('string runs past the record')
    return bytes(buf[pos:end]).decode('utf-8'), end


def _string_map(buf: Any, pos: int) -> Tuple[Dict[str, str], int]:
    (length,) = _U32.unpack_from(buf, pos)
    pos += 4
    end = pos + length
    out: Dict[str, str] = {}
    while pos < end:
        key, pos = _string(buf, pos)
        value, pos = _string(buf, pos)
        out[key] = value
    return out, end


def _decompress(compression: str, data: Any, size: int) -> bytes:
    if compression == '':
        return bytes(data)
    if compression == 'zstd':
        import zstandard
        return zstandard.ZstdDecompressor().decompress(bytes(data), max_output_size=size)
    if compression == 'lz4':
        import lz4.frame  # type: ignore[import-untyped]
        return bytes(lz4.frame.decompress(bytes(data)))
    raise EbacValueError('compression', f'unsupported chunk compression {compression!r}')


def _walk(buf: Any, pos: int, end: int, result: ScanResult, keep_data: bool,
          in_chunk: bool, wanted: Optional[set]) -> Tuple[int, bool]:
    """
    Parse the records in ``buf[pos:end]`` into ``result``.

    Only messages of the topics in ``wanted`` (all when None) are kept. Returns (offset after
    the last complete record, True when DataEnd/Footer was reached).
    """
    keep: Dict[int, bool] = {}
    channels = result.channels
    messages = result.messages
    append = messages.append
    unpack_head = _RECORD_HEAD.unpack_from
    unpack_msg = _MESSAGE_HEAD.unpack_from
    while pos + 9 <= end:
        opcode, length = unpack_head(buf, pos)
        body = pos + 9
        stop = body + length
        if stop > end:
            # a record cut off by the end of the file (the chunk being written at a SIGKILL)
            if opcode == OP_CHUNK and not in_chunk:
                result.dropped_chunks += 1
            break
        if opcode == OP_MESSAGE:
            channel_id, sequence, log_time, publish_time = unpack_msg(buf, body)
            if wanted is not None:
                use = keep.get(channel_id)
                if use is None:
                    channel = channels.get(channel_id)
                    use = keep[channel_id] = channel is not None and channel.topic in wanted
                if not use:
                    pos = stop
                    continue
            data = bytes(buf[body + 22:stop]) if keep_data else b''
            append((channel_id, sequence, log_time, publish_time, data))
        elif opcode == OP_CHUNK and not in_chunk:
            if not _read_chunk(buf, body, stop, result, keep_data, wanted):
                result.dropped_chunks += 1
            else:
                result.complete_chunks += 1
        elif opcode == OP_SCHEMA:
            (schema_id,) = _U16.unpack_from(buf, body)
            name, p = _string(buf, body + 2)
            encoding, p = _string(buf, p)
            (size,) = _U32.unpack_from(buf, p)
            result.schemas[schema_id] = SchemaInfo(
                schema_id, name, encoding, bytes(buf[p + 4:p + 4 + size]))
        elif opcode == OP_CHANNEL:
            channel_id, schema_id = struct.unpack_from('<HH', buf, body)
            topic, p = _string(buf, body + 4)
            encoding, p = _string(buf, p)
            meta, p = _string_map(buf, p)
            result.channels[channel_id] = ChannelInfo(
                channel_id, schema_id, topic, encoding, meta)
        elif opcode == OP_HEADER:
            result.profile, p = _string(buf, body)
            result.library, p = _string(buf, p)
        elif opcode == OP_METADATA:
            name, p = _string(buf, body)
            meta, p = _string_map(buf, p)
            result.metadata.append((name, meta))
        elif opcode in (OP_DATA_END, OP_FOOTER) and not in_chunk:
            return stop, True
        pos = stop
    return pos, False


def _read_chunk(buf: Any, body: int, stop: int, result: ScanResult, keep_data: bool,
                wanted: Optional[set]) -> bool:
    """Parse one Chunk record; return False (and add nothing) when it is corrupt."""
    try:
        _start, _end, size, crc = _CHUNK_HEAD.unpack_from(buf, body)
        compression, p = _string(buf, body + 28)
        (records_length,) = _U64.unpack_from(buf, p)
        p += 8
        if p + records_length > stop:
            return False
        records = _decompress(compression, buf[p:p + records_length], size)
    except Exception:  # a corrupt chunk: count it as dropped, keep the rest of the file
        return False
    if len(records) != size or (crc != 0 and zlib.crc32(records) != crc):
        return False
    # Parse into a scratch result first so that a chunk is taken whole or not at all.
    scratch = ScanResult(schemas=dict(result.schemas), channels=dict(result.channels))
    try:
        last, _ = _walk(records, 0, len(records), scratch, keep_data, True, wanted)
    except (struct.error, UnicodeDecodeError):
        return False
    if last != len(records):
        return False
    result.schemas.update(scratch.schemas)
    result.channels.update(scratch.channels)
    result.metadata.extend(scratch.metadata)
    result.messages.extend(scratch.messages)
    return True


def _open_buffer(path: PathLike) -> Tuple[Any, Any]:
    handle = open(path, 'rb')
    try:
        size = Path(path).stat().st_size
        if size == 0:
            return handle, b''
        return handle, mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ)
    except Exception:
        handle.close()
        raise


def scan(path: PathLike, topics: Optional[Iterable[str]] = None,
         keep_data: bool = True) -> ScanResult:
    """
    Read an MCAP file sequentially, tolerating a missing summary and a cut-off end.

    Every complete record is used; a chunk is used only when it is complete (and its CRC, if
    written, matches). ``topics`` keeps only the messages of those topics (channels are kept
    in full). Raises :class:`EbacValueError` when the file does not start with the MCAP magic.
    """
    wanted = None if topics is None else set(topics)
    handle, buf = _open_buffer(path)
    try:
        if bytes(buf[:8]) != MAGIC:
            raise EbacValueError('path', f'{path} is not an MCAP file (bad magic)')
        result = ScanResult()
        last, done = _walk(buf, 8, len(buf), result, keep_data, False, wanted)
        result.valid_bytes = last
        result.complete = done
        return result
    finally:
        if isinstance(buf, mmap.mmap):
            buf.close()
        handle.close()


def read_metadata(path: PathLike, name: Optional[str] = None) -> List[Dict[str, str]]:
    """
    Return the entries of the file's Metadata records (those named ``name``; all when None).

    Only top-level records are read (MCAP writers put Metadata records outside chunks): chunks
    are skipped by their length, not decompressed, so this is fast on large bags and also
    reads a bag without summary or with a cut-off end. The records come in file order; with
    ``name`` None each entry dict gets the record name under the key ``''``.
    """
    out: List[Dict[str, str]] = []
    handle, buf = _open_buffer(path)
    try:
        if bytes(buf[:8]) != MAGIC:
            raise EbacValueError('path', f'{path} is not an MCAP file (bad magic)')
        pos, end = 8, len(buf)
        while pos + 9 <= end:
            opcode, length = _RECORD_HEAD.unpack_from(buf, pos)
            body = pos + 9
            stop = body + length
            if stop > end or opcode in (OP_DATA_END, OP_FOOTER):
                break
            if opcode == OP_METADATA:
                try:
                    record, p = _string(buf, body)
                    meta, p = _string_map(buf, p)
                except (struct.error, UnicodeDecodeError):
                    break
                if name is None:
                    out.append({'': record, **meta})
                elif record == name:
                    out.append(meta)
            pos = stop
    finally:
        if isinstance(buf, mmap.mmap):
            buf.close()
        handle.close()
    return out


#: Name of the metadata records holding one node's parameters (written by mcap_recorder).
PARAMETERS_METADATA = 'ebac_ros/parameters'


def read_parameter_snapshots(path: PathLike) -> Dict[str, Tuple[int, Dict[str, Any]]]:
    """
    Return {node: (stamp_ns, {name: value})} of the bag's parameter snapshot records.

    ``node`` is the full node name (``/joint_sim``), ``stamp_ns`` the system time of the
    snapshot (0 when unknown). Records whose YAML does not parse to a mapping are skipped;
    a later record of the same node replaces an earlier one.
    """
    import yaml  # type: ignore[import-untyped]
    out: Dict[str, Tuple[int, Dict[str, Any]]] = {}
    for entry in read_metadata(path, PARAMETERS_METADATA):
        try:
            values = yaml.safe_load(entry.get('yaml', ''))
            stamp_ns = int(entry.get('stamp_ns', '0') or 0)
        except (yaml.YAMLError, ValueError):
            continue
        node = entry.get('node', '')
        if node and isinstance(values, dict):
            out[node] = (stamp_ns, {str(k): v for k, v in values.items()})
    return out


def summary(path: PathLike) -> Any:
    """Return the ``mcap`` Summary of a finished file, or None (no or unreadable summary)."""
    from mcap.reader import SeekingReader
    try:
        with open(path, 'rb') as stream:
            return SeekingReader(stream).get_summary()
    except Exception:  # truncated file: no footer; the caller falls back to scan()
        return None


# ---------------------------------------------------------------------------- streaming
@dataclass(frozen=True)
class MessageBatch:
    """
    The messages of one chunk (or of a run of unchunked message records), in file order.

    ``messages`` holds (topic, log_time_ns, data); ``offset`` is the number of file bytes read
    so far and ``size`` the file size, for progress reports.
    """

    messages: List[Tuple[str, int, bytes]]
    offset: int
    size: int


#: Unchunked message records handed out per batch by :func:`iter_batches`.
_LOOSE_BATCH = 4096


def iter_batches(path: PathLike, topics: Optional[Iterable[str]] = None
                 ) -> Iterator[MessageBatch]:
    """
    Yield the messages chunk by chunk, in file order, reading the file sequentially.

    Memory stays bounded by one chunk whatever the length of the bag: records are read with
    plain file reads (no memory map, whose touched pages would count as resident) and each
    chunk is decompressed, handed out and dropped. Like :func:`scan` it needs no summary and
    stops at a cut-off record (a killed recorder's last chunk); a corrupt chunk is skipped.
    Messages are in file order, which is the recorder's reception order; within a topic that
    is the order of its header stamps for the package's nodes.
    """
    wanted = None if topics is None else set(topics)
    size = Path(path).stat().st_size
    with open(path, 'rb') as stream:
        if stream.read(8) != MAGIC:
            raise EbacValueError('path', f'{path} is not an MCAP file (bad magic)')
        result = ScanResult()
        loose: List[Tuple[str, int, bytes]] = []
        offset = 8
        while True:
            head = stream.read(9)
            if len(head) < 9:
                break
            _opcode, length = _RECORD_HEAD.unpack_from(head, 0)
            body = stream.read(length)
            if len(body) < length:
                break
            offset += 9 + length
            record = head + body
            _last, done = _walk(record, 0, len(record), result, True, False, wanted)
            if result.messages:
                names = result.channels
                batch = [(names[m[0]].topic, m[2], m[4]) for m in result.messages]
                result.messages.clear()
                if _opcode == OP_MESSAGE:
                    loose.extend(batch)
                    if len(loose) < _LOOSE_BATCH:
                        continue
                    batch, loose = loose, []
                elif loose:
                    yield MessageBatch(loose, offset, size)
                    loose = []
                yield MessageBatch(batch, offset, size)
            if done:
                break
        if loose:
            yield MessageBatch(loose, offset, size)


# ---------------------------------------------------------------------------- raw access
@dataclass(frozen=True)
class RawMessages:
    """The raw messages of one topic in log-time order."""

    topic: str
    type_name: str
    log_time_ns: np.ndarray
    publish_time_ns: np.ndarray
    data: Tuple[bytes, ...]


def _log_time_order(messages: Sequence[Tuple[int, int, int, int, bytes]]) -> List[int]:
    times = [m[2] for m in messages]
    if all(a <= b for a, b in zip(times, times[1:])):
        return list(range(len(times)))
    return sorted(range(len(times)), key=times.__getitem__)  # stable: file order on ties


def iter_raw(path: PathLike, topics: Optional[Iterable[str]] = None
             ) -> Iterator[Tuple[str, int, bytes]]:
    """
    Yield (topic, log_time_ns, data) of every message in log-time order.

    Works on finished files and on files without a summary (a killed recorder): then the
    complete chunks are read sequentially.
    """
    result = scan(path, topics)
    names = {cid: channel.topic for cid, channel in result.channels.items()}
    messages = result.messages
    for index in _log_time_order(messages):
        channel_id, _seq, log_time, _pub, data = messages[index]
        yield names[channel_id], log_time, data


def read_raw(path: PathLike, topics: Optional[Iterable[str]] = None) -> Dict[str, RawMessages]:
    """Return the raw messages per topic (log-time order), e.g. for the vectorised decoders."""
    result = scan(path, topics)
    per_channel: Dict[int, List[Tuple[int, int, int, int, bytes]]] = {}
    for message in result.messages:
        per_channel.setdefault(message[0], []).append(message)
    out: Dict[str, RawMessages] = {}
    for channel_id, messages in per_channel.items():
        channel = result.channels[channel_id]
        order = _log_time_order(messages)
        schema = result.schemas.get(channel.schema_id)
        out[channel.topic] = RawMessages(
            topic=channel.topic,
            type_name=schema.name if schema is not None else '',
            log_time_ns=np.array([messages[i][2] for i in order], dtype=np.int64),
            publish_time_ns=np.array([messages[i][3] for i in order], dtype=np.int64),
            data=tuple(messages[i][4] for i in order),
        )
    return out


def topic_types(path: PathLike) -> Dict[str, str]:
    """Return {topic: 'pkg/msg/Type'} of the channels in the file."""
    info = summary(path)
    if info is not None and info.channels:
        return {c.topic: info.schemas[c.schema_id].name if c.schema_id in info.schemas else ''
                for c in info.channels.values()}
    result = scan(path, keep_data=False)
    return {c.topic: result.schemas[c.schema_id].name if c.schema_id in result.schemas else ''
            for c in result.channels.values()}


def message_counts(path: PathLike) -> Dict[str, int]:
    """Return {topic: message count}: from the summary statistics, else by a scan."""
    info = summary(path)
    if info is not None and info.statistics is not None:
        counts = info.statistics.channel_message_counts
        return {c.topic: int(counts.get(cid, 0)) for cid, c in info.channels.items()}
    result = scan(path, keep_data=False)
    out = {c.topic: 0 for c in result.channels.values()}
    for message in result.messages:
        out[result.channels[message[0]].topic] += 1
    return out


# ---------------------------------------------------------------------------- CDR decoding
def _align(pos: int, size: int) -> int:
    """Align a body offset (relative to the byte after the encapsulation header)."""
    return (pos + size - 1) & ~(size - 1)


class _Layout:
    """Offsets of one JointState message, absolute in the buffer (header included)."""

    __slots__ = ('names', 'arrays', 'key_columns', 'end')

    def __init__(self, names: Tuple[str, ...], arrays: Tuple[Tuple[int, int], ...],
                 key_columns: List[int], end: int) -> None:
        self.names = names
        self.arrays = arrays          # (absolute offset of first float64, count) x3
        self.key_columns = key_columns  # bytes that fix the layout (lengths, counts, text)
        self.end = end


def _cdr_cursor(data: bytes) -> Tuple[str, int, List[int], Callable[[int], Tuple[int, int]]]:
    """
    Return (endian, base, key, read_u32) for parsing one CDR message.

    ``read_u32(pos)`` reads an aligned uint32 at ``pos`` (relative to the byte after the 4-byte
    encapsulation header, ``base``) and records its bytes in ``key``, the list of byte offsets
    that fix the message's layout.
    """
    if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
        raise EbacValueError('data', 'not a CDR message (bad encapsulation header)')
    endian = '<' if data[1] == 1 else '>'
    u32 = struct.Struct(endian + 'I')
    base = 4
    key: List[int] = []

    def read_u32(pos: int) -> Tuple[int, int]:
        pos = _align(pos, 4)
        (value,) = u32.unpack_from(data, base + pos)
        key.extend(range(base + pos, base + pos + 4))
        return value, pos + 4

    return endian, base, key, read_u32


def _parse_joint_state(data: bytes) -> Tuple[int, Tuple[str, ...], List[np.ndarray], _Layout]:
    """Parse one JointState CDR message with struct (either endianness)."""
    endian, base, key, read_u32 = _cdr_cursor(data)
    try:
        sec, nanosec = struct.unpack_from(endian + 'iI', data, base)
        pos = 8
        length, pos = read_u32(pos)           # header.frame_id
        key.extend(range(base + pos, base + pos + length))
        pos += length
        count, pos = read_u32(pos)            # name[]
        names = []
        for _ in range(count):
            length, pos = read_u32(pos)
            key.extend(range(base + pos, base + pos + length))
            names.append(bytes(data[base + pos:base + pos + length - 1]).decode('utf-8'))
            pos += length
        arrays = []
        values = []
        for _ in range(3):                    # position, velocity, effort
            count, pos = read_u32(pos)
            if count:
                pos = _align(pos, 8)
            start = base + pos
            if start + 8 * count > len(data):
                raise struct.error('float64 array runs past the message')
            values.append(np.frombuffer(data, dtype=endian + 'f8', count=count, offset=start)
                          .astype(np.float64))
            arrays.append((start, count))
            pos += 8 * count
    except (struct.error, UnicodeDecodeError) as err:
        raise EbacValueError('data', f'not a sensor_msgs/JointState CDR message: {err}') from err
    stamp_ns = int(sec) * 1_000_000_000 + int(nanosec)
    layout = _Layout(tuple(names), tuple(arrays), key, base + pos)
    return stamp_ns, tuple(names), values, layout


@dataclass(frozen=True)
class JointStateBatch:
    """
    Many sensor_msgs/JointState messages of one layout, as arrays.

    ``position``, ``velocity`` and ``effort`` have one row per message and one column per
    entry; an array the messages leave empty has 0 columns.
    """

    stamp_ns: np.ndarray
    names: Tuple[str, ...]
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray

    def __len__(self) -> int:
        return int(self.stamp_ns.shape[0])

    def column(self, name: str, array: str = 'position') -> np.ndarray:
        """Return the column of entry ``name`` of ``array`` ('position', 'velocity', 'effort')."""
        try:
            index = self.names.index(name)
        except ValueError as err:
            raise EbacValueError('name', f'{name!r} is not one of {self.names}') from err
        return getattr(self, array)[:, index]


def decode_joint_states(messages: Sequence[bytes]) -> JointStateBatch:
    """
    Decode raw JointState CDR messages that share names and array lengths.

    Raises
    ------
    EbacValueError
        When a message is not a JointState or the messages differ in names or array lengths.

    """
    n = len(messages)
    if n == 0:
        empty = np.zeros((0, 0))
        return JointStateBatch(np.zeros(0, dtype=np.int64), (), empty, empty, empty.copy())
    stamp = np.empty(n, dtype=np.int64)
    ref_names: Optional[Tuple[str, ...]] = None
    ref_counts: Optional[Tuple[int, int, int]] = None
    out: List[Optional[np.ndarray]] = [None, None, None]

    def check(names: Tuple[str, ...], counts: Tuple[int, int, int], index: int) -> None:
        nonlocal ref_names, ref_counts
        if ref_names is None:
            ref_names, ref_counts = names, counts
            for j in range(3):
                out[j] = np.empty((n, counts[j]), dtype=np.float64)
            return
        if names != ref_names:
            raise EbacValueError(
                'messages', f'message {index} has names {names}, message 0 has {ref_names}')
        if counts != ref_counts:
            raise EbacValueError(
                'messages', f'message {index} has array lengths {counts}, expected {ref_counts}')

    groups: Dict[Tuple[int, int], List[int]] = {}
    for i, data in enumerate(messages):
        groups.setdefault((len(data), data[1] if len(data) > 1 else -1), []).append(i)
    for (length, _endian), indices in sorted(groups.items(), key=lambda kv: kv[1][0]):
        first = indices[0]
        stamp0, names, values, layout = _parse_joint_state(messages[first])
        counts = tuple(c for _, c in layout.arrays)
        check(names, counts, first)  # type: ignore[arg-type]
        rest = indices
        if len(indices) > 1 and messages[first][1] == 1:
            rest = _decode_group(messages, indices, layout, stamp, out, length)
        for i in rest:
            stamp_i, names_i, values_i, layout_i = _parse_joint_state(messages[i])
            check(names_i, tuple(c for _, c in layout_i.arrays), i)  # type: ignore[arg-type]
            stamp[i] = stamp_i
            for j in range(3):
                out[j][i] = values_i[j]  # type: ignore[index]
    position, velocity, effort = out
    assert position is not None and velocity is not None and effort is not None
    return JointStateBatch(stamp, ref_names or (), position, velocity, effort)


def _decode_group(messages: Sequence[bytes], indices: List[int], layout: _Layout,
                  stamp: np.ndarray, out: List[Optional[np.ndarray]], length: int) -> List[int]:
    """
    Decode the rows of one same-length little-endian group at once.

    Returns the indices whose layout bytes differ from the group's first message (to be
    parsed one by one).
    """
    rows = np.frombuffer(b''.join(messages[i] for i in indices), dtype=np.uint8)
    rows = rows.reshape(len(indices), length)
    idx = np.asarray(indices)
    if layout.key_columns:
        cols = np.asarray(layout.key_columns)
        same = (rows[:, cols] == rows[0, cols]).all(axis=1)
    else:
        same = np.ones(len(indices), dtype=bool)
    good = rows[same]
    good_idx = idx[same]
    head = np.ascontiguousarray(good[:, 4:12])
    sec = head[:, 0:4].copy().view('<i4')[:, 0].astype(np.int64)
    nanosec = head[:, 4:8].copy().view('<u4')[:, 0].astype(np.int64)
    stamp[good_idx] = sec * 1_000_000_000 + nanosec
    for j, (start, count) in enumerate(layout.arrays):
        if count:
            block = np.ascontiguousarray(good[:, start:start + 8 * count])
            out[j][good_idx] = block.view('<f8')  # type: ignore[index]
    return [int(i) for i in idx[~same]]


def _parse_float64_multiarray(data: bytes) -> Tuple[np.ndarray, List[int], int]:
    endian, base, key, read_u32 = _cdr_cursor(data)
    try:
        dims, pos = read_u32(0)               # layout.dim[]
        for _ in range(dims):
            length, pos = read_u32(pos)       # label
            key.extend(range(base + pos, base + pos + length))
            pos += length
            _size, pos = read_u32(pos)
            _stride, pos = read_u32(pos)
        _offset, pos = read_u32(pos)          # layout.data_offset
        count, pos = read_u32(pos)            # data[]
        if count:
            pos = _align(pos, 8)
        start = base + pos
        if start + 8 * count > len(data):
            raise struct.error('data runs past the message')
        values = np.frombuffer(data, dtype=endian + 'f8', count=count, offset=start)
    except struct.error as err:
        raise EbacValueError(
            'data', f'not a std_msgs/Float64MultiArray CDR message: {err}') from err
    return values.astype(np.float64), key, start


def decode_float64_multiarray(messages: Sequence[bytes]) -> np.ndarray:
    """
    Decode raw Float64MultiArray messages of one length into a float64[N, k] array.

    Raises
    ------
    EbacValueError
        When a message is not a Float64MultiArray or the data lengths differ.

    """
    n = len(messages)
    if n == 0:
        return np.zeros((0, 0))
    result: Optional[np.ndarray] = None
    groups: Dict[Tuple[int, int], List[int]] = {}
    for i, data in enumerate(messages):
        groups.setdefault((len(data), data[1] if len(data) > 1 else -1), []).append(i)
    for (length, _endian), indices in sorted(groups.items(), key=lambda kv: kv[1][0]):
        values, key, start = _parse_float64_multiarray(messages[indices[0]])
        if result is None:
            result = np.empty((n, values.shape[0]))
        rest = indices
        if len(indices) > 1 and messages[indices[0]][1] == 1:
            rows = np.frombuffer(b''.join(messages[i] for i in indices), dtype=np.uint8)
            rows = rows.reshape(len(indices), length)
            cols = np.asarray(key)
            same = (rows[:, cols] == rows[0, cols]).all(axis=1)
            idx = np.asarray(indices)
            if values.shape[0] != result.shape[1]:
                raise EbacValueError(
                    'messages', f'message {indices[0]} has {values.shape[0]} values, '
                    f'expected {result.shape[1]}')
            block = np.ascontiguousarray(rows[same][:, start:start + 8 * values.shape[0]])
            result[idx[same]] = block.view('<f8').reshape(int(same.sum()), values.shape[0])
            rest = [int(i) for i in idx[~same]]
        for i in rest:
            values_i, _key, _start = _parse_float64_multiarray(messages[i])
            if values_i.shape[0] != result.shape[1]:
                raise EbacValueError(
                    'messages', f'message {i} has {values_i.shape[0]} values, '
                    f'expected {result.shape[1]}')
            result[i] = values_i
    assert result is not None
    return result


def decode_float64(messages: Sequence[bytes]) -> np.ndarray:
    """Decode raw std_msgs/Float64 messages into a float64[N] array."""
    out = np.empty(len(messages))
    little = [i for i, d in enumerate(messages) if len(d) >= 12 and d[:2] == b'\x00\x01']
    if little:
        joined = b''.join(messages[i][4:12] for i in little)
        out[little] = np.frombuffer(joined, dtype='<f8')
    for i, data in enumerate(messages):
        if len(data) >= 12 and data[:2] == b'\x00\x01':
            continue
        if len(data) < 12 or data[:2] != b'\x00\x00':
            raise EbacValueError('data', f'message {i} is not a std_msgs/Float64 CDR message')
        (out[i],) = struct.unpack_from('>d', data, 4)
    return out


# ---------------------------------------------------------------------------- parameters
_PARAMETER_FIELDS = {
    1: 'bool_value', 2: 'integer_value', 3: 'double_value', 4: 'string_value',
    5: 'byte_array_value', 6: 'bool_array_value', 7: 'integer_array_value',
    8: 'double_array_value', 9: 'string_array_value',
}


def _parameter_value(value: Any) -> Any:
    name = _PARAMETER_FIELDS.get(int(value.type))
    if name is None:
        return None
    result = getattr(value, name)
    if isinstance(result, np.ndarray):
        return result.tolist()
    if isinstance(result, (list, tuple)):
        return list(result)
    return result


def _deserialize(store: Any, data: bytes, type_name: str) -> Any:
    """
    Deserialize with rosbags, accepting trailing bytes after the CDR.

    rosbags rejects more than 3 bytes after the message; Fast DDS's ``serialize_message``
    returns such buffers (it counts padding it does not write), so parse those without the
    length check.
    """
    from rosbags.serde import SerdeError
    try:
        return store.deserialize_cdr(data, type_name)
    except SerdeError:
        if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
            raise
        definition = store.get_msgdef(type_name)
        parse = definition.deserialize_cdr_le if data[1] else definition.deserialize_cdr_be
        message, _end = parse(memoryview(data)[4:], 0, definition.cls, store)
        return message


def read_parameter_events(path: PathLike, topic: str = '/parameter_events'
                          ) -> List[Tuple[int, str, List[Tuple[str, Any]]]]:
    """
    Return (stamp_ns, node_name, [(parameter name, value)]) of each ParameterEvent.

    New and changed parameters carry their value (Python bool/int/float/str/list); deleted
    parameters carry None. Deserialized with the rosbags Jazzy typestore (no rclpy).
    """
    events = []
    for _topic, _log_time, data in iter_raw(path, [topic]):
        event = decode_parameter_event(data)
        changes = list(event.new) + list(event.changed)
        changes += [(name, None) for name in event.deleted]
        events.append((event.stamp_ns, event.node, changes))
    return events


@dataclass(frozen=True)
class ParameterEventRecord:
    """
    One rcl_interfaces/ParameterEvent as plain values.

    ``new`` are the parameters a node declared, ``changed`` those set afterwards (e.g. by
    ``ros2 param set``), both as (name, value); ``deleted`` the names of undeclared ones.
    """

    stamp_ns: int
    node: str
    new: Tuple[Tuple[str, Any], ...]
    changed: Tuple[Tuple[str, Any], ...]
    deleted: Tuple[str, ...]


def decode_parameter_event(data: bytes) -> ParameterEventRecord:
    """Decode one raw ParameterEvent (rosbags Jazzy typestore, no rclpy)."""
    from ebac_ros.bag.schemas import typestore
    msg = _deserialize(typestore(), data, 'rcl_interfaces/msg/ParameterEvent')
    return ParameterEventRecord(
        stamp_ns=int(msg.stamp.sec) * 1_000_000_000 + int(msg.stamp.nanosec),
        node=str(msg.node),
        new=tuple((str(p.name), _parameter_value(p.value)) for p in msg.new_parameters),
        changed=tuple((str(p.name), _parameter_value(p.value)) for p in msg.changed_parameters),
        deleted=tuple(str(p.name) for p in msg.deleted_parameters))
