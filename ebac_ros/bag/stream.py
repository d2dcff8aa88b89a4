"""
Streaming a bag with its integrity checked: :class:`BagStream`, :func:`iter_batches`.

No rclpy import.
"""

from dataclasses import dataclass, field
from pathlib import Path
import struct
from typing import Any, Dict, Iterable, Iterator, List, Optional, Tuple
import zlib

from ebac_ros.bag.records import (_CHUNK_HEAD, _decompress, _RECORD_HEAD, _string, _U64, _walk,
                                  ChannelInfo, MAGIC, OP_CHUNK, OP_DATA_END, OP_FOOTER,
                                  OP_MESSAGE, PathLike, ScanResult, SchemaInfo, summary)
from ebac_ros.core.errors import EbacValueError


# ---------------------------------------------------------------------------- integrity
#: Opcodes of the MCAP specification; anything else in the data section is damage.
_KNOWN_OPCODES = frozenset(range(0x01, 0x10))


@dataclass(frozen=True)
class Damage:
    """
    One unreadable part of a bag file.

    ``kind`` is 'crc' (a chunk's records fail their CRC), 'decompress', 'length' (a length
    field disagrees with the record), 'record' (a record inside a chunk is malformed),
    'truncated' (the file ends inside a record) or 'unreadable' (no valid record from here:
    the rest of the file is skipped). ``log_start_ns``/``log_end_ns`` are the log times the
    chunk header or index gives (None when unknown), ``topics`` the topics it held when the
    summary's chunk index says so.
    """

    file: str
    offset: int
    kind: str
    detail: str
    log_start_ns: Optional[int] = None
    log_end_ns: Optional[int] = None
    topics: Tuple[str, ...] = ()


@dataclass
class Integrity:
    """
    What reading a bag found about its state, filled while it is streamed.

    ``complete`` is True when every file's data section ended properly and nothing was
    damaged; ``expected_counts`` the per-topic message counts of the summaries (None: some
    file has no summary).
    """

    files: List[str] = field(default_factory=list)
    ended: Dict[str, bool] = field(default_factory=dict)
    indexed: Dict[str, bool] = field(default_factory=dict)
    damage: List[Damage] = field(default_factory=list)
    chunks_read: int = 0
    summary_counts: Dict[str, int] = field(default_factory=dict)
    without_summary: List[str] = field(default_factory=list)
    #: files that do not end with the MCAP magic (summary or footer cut off or damaged)
    unfinished: List[str] = field(default_factory=list)

    @property
    def expected_counts(self) -> Optional[Dict[str, int]]:
        """Return the summaries' message counts per topic (None: a file has no summary)."""
        return None if self.without_summary else dict(self.summary_counts)

    @property
    def complete(self) -> bool:
        """Return True when every file ended properly and no part was damaged."""
        return (all(self.ended.get(f, False) for f in self.files) and not self.damage
                and not self.unfinished)


class BagStream:
    """
    Stream one MCAP file chunk by chunk, checking every chunk (lengths, decompression, CRC).

    A file with a summary is read by its chunk index (a corrupt length between chunks cannot
    derail the read; every indexed chunk is tried); a file without one (a killed recorder)
    sequentially, up to the first record that cannot be valid. Iterating yields, per chunk,
    the list of (channel_id, sequence, log_time_ns, publish_time_ns, data) of the wanted
    topics; ``channels``, ``schemas`` and ``metadata`` grow as records are met, and damage is
    recorded in ``integrity``. Memory is one chunk whatever the file's length.
    """

    def __init__(self, path: PathLike, topics: Optional[Iterable[str]] = None,
                 integrity: Optional[Integrity] = None) -> None:
        self.path = Path(path)
        self.wanted = None if topics is None else set(topics)
        self.integrity = integrity if integrity is not None else Integrity()
        self.size = self.path.stat().st_size
        self.offset = 0
        self.result = ScanResult()
        self._summary = summary(self.path)
        name = str(self.path)
        if name not in self.integrity.files:
            self.integrity.files.append(name)
        if self._summary is not None:
            self.result.schemas.update({
                k: SchemaInfo(k, v.name, v.encoding, bytes(v.data))
                for k, v in self._summary.schemas.items()})
            self.result.channels.update({
                k: ChannelInfo(k, v.schema_id, v.topic, v.message_encoding, dict(v.metadata))
                for k, v in self._summary.channels.items()})
            stats = self._summary.statistics
            if stats is not None:
                counts = self.integrity.summary_counts
                for cid, n in stats.channel_message_counts.items():
                    channel = self._summary.channels.get(cid)
                    if channel is not None:
                        counts[channel.topic] = counts.get(channel.topic, 0) + int(n)
        if self._summary is None or self._summary.statistics is None:
            self.integrity.without_summary.append(name)
        with open(self.path, 'rb') as stream:
            stream.seek(max(0, self.size - 8))
            if self.size < 16 or stream.read(8) != MAGIC:
                self.integrity.unfinished.append(name)
        self.chunks_seen = 0

    @property
    def channels(self) -> Dict[int, ChannelInfo]:
        """Return the channels met so far (all of them for a file with a summary)."""
        return self.result.channels

    @property
    def schemas(self) -> Dict[int, SchemaInfo]:
        """Return the schemas met so far."""
        return self.result.schemas

    def _damage(self, offset: int, kind: str, detail: str, head: Optional[Tuple] = None,
                topics: Tuple[str, ...] = ()) -> None:
        start = end = None
        if head is not None:
            start, end = int(head[0]), int(head[1])
        self.integrity.damage.append(Damage(str(self.path), offset, kind, detail, start, end,
                                            topics))

    def _indexed_chunks(self) -> Optional[List[Any]]:
        info = self._summary
        if info is None or not info.chunk_indexes:
            return None
        stats = info.statistics
        if stats is not None and stats.chunk_count != len(info.chunk_indexes):
            return None
        return sorted(info.chunk_indexes, key=lambda c: c.chunk_start_offset)

    def __iter__(self) -> Iterator[List[Tuple[int, int, int, int, bytes]]]:
        """Yield the wanted messages chunk by chunk (file order)."""
        with open(self.path, 'rb') as stream:
            if stream.read(8) != MAGIC:
                raise EbacValueError('path', f'{self.path} is not an MCAP file (bad magic)')
            indexed = self._indexed_chunks()
            self.integrity.indexed[str(self.path)] = indexed is not None
            if indexed is not None:
                yield from self._by_index(stream, indexed)
                self.integrity.ended[str(self.path)] = True
            else:
                yield from self._sequential(stream)

    def _chunk(self, body: bytes, offset: int,
               topics: Tuple[str, ...] = ()) -> Optional[List[Tuple[int, int, int, int, bytes]]]:
        """Return the chunk's wanted messages, or None (damage recorded)."""
        self.chunks_seen += 1
        head = None
        try:
            head = _CHUNK_HEAD.unpack_from(body, 0)
            compression, p = _string(body, 28)
            (records_length,) = _U64.unpack_from(body, p)
            p += 8
        except (struct.error, UnicodeDecodeError) as err:
            self._damage(offset, 'length', f'chunk header: {err}', head, topics)
            return None
        if p + records_length != len(body):
            self._damage(offset, 'length', f'chunk records length {records_length} does not '
                         f'fit the record ({len(body) - p} bytes)', head, topics)
            return None
        size, crc = head[2], head[3]
        try:
            records = _decompress(compression, memoryview(body)[p:], size)
        except EbacValueError:
            raise
        except Exception as err:  # zstd/lz4 raise their own errors on corrupt data
            self._damage(offset, 'decompress', f'{compression}: {err}', head, topics)
            return None
        if len(records) != size:
            self._damage(offset, 'length', f'chunk holds {len(records)} bytes, its header '
                         f'says {size}', head, topics)
            return None
        if crc != 0 and zlib.crc32(records) != crc:
            self._damage(offset, 'crc', 'chunk CRC mismatch', head, topics)
            return None
        scratch = ScanResult(schemas=dict(self.result.schemas),
                             channels=dict(self.result.channels))
        try:
            last, _ = _walk(records, 0, len(records), scratch, True, True, self.wanted)
        except (struct.error, UnicodeDecodeError) as err:
            self._damage(offset, 'record', f'malformed record in chunk: {err}', head, topics)
            return None
        if last != len(records):
            self._damage(offset, 'record', 'a record runs past the end of its chunk', head,
                         topics)
            return None
        self.result.schemas.update(scratch.schemas)
        self.result.channels.update(scratch.channels)
        self.result.metadata.extend(scratch.metadata)
        self.integrity.chunks_read += 1
        return scratch.messages

    def _by_index(self, stream: Any, indexes: List[Any]
                  ) -> Iterator[List[Tuple[int, int, int, int, bytes]]]:
        channels = self.result.channels
        for index in indexes:
            offset = int(index.chunk_start_offset)
            topics = tuple(sorted({channels[c].topic for c in index.message_index_offsets
                                   if c in channels}))
            head_range = (index.message_start_time, index.message_end_time)
            if offset + index.chunk_length > self.size or index.chunk_length < 9:
                self.chunks_seen += 1
                self.integrity.damage.append(Damage(
                    str(self.path), offset, 'truncated', 'indexed chunk beyond the file end',
                    int(head_range[0]), int(head_range[1]), topics))
                continue
            stream.seek(offset)
            raw = stream.read(index.chunk_length)
            opcode, length = _RECORD_HEAD.unpack_from(raw, 0)
            self.offset = offset + len(raw)
            if opcode != OP_CHUNK or 9 + length != index.chunk_length:
                self.chunks_seen += 1
                self.integrity.damage.append(Damage(
                    str(self.path), offset, 'length', f'record at the indexed chunk offset: '
                    f'opcode {opcode:#x}, length {length}', int(head_range[0]),
                    int(head_range[1]), topics))
                continue
            messages = self._chunk(raw[9:], offset, topics)
            if messages:
                yield messages

    def _sequential(self, stream: Any) -> Iterator[List[Tuple[int, int, int, int, bytes]]]:
        offset = 8
        loose: List[Tuple[int, int, int, int, bytes]] = []
        name = str(self.path)
        self.integrity.ended[name] = False
        while True:
            head = stream.read(9)
            if not head:
                self._damage(offset, 'truncated', 'the file ends without a DataEnd record')
                break
            if len(head) < 9:
                self._damage(offset, 'truncated', 'the file ends inside a record head')
                break
            opcode, length = _RECORD_HEAD.unpack_from(head, 0)
            if opcode not in _KNOWN_OPCODES:
                self._damage(offset, 'unreadable', f'no MCAP record at this offset (opcode '
                             f'{opcode:#x}); {self.size - offset} bytes skipped')
                break
            if offset + 9 + length > self.size:
                chunk_head = None
                if opcode == OP_CHUNK:
                    first = stream.read(28)
                    if len(first) == 28:
                        chunk_head = _CHUNK_HEAD.unpack_from(first, 0)
                self._damage(offset, 'truncated', f'record (opcode {opcode:#x}) of {length} '
                             f'bytes cut off by the end of the file', chunk_head)
                break
            body = stream.read(length)
            self.offset = offset = offset + 9 + length
            if opcode == OP_MESSAGE:
                _walk(head + body, 0, 9 + length, self.result, True, False, self.wanted)
                loose.extend(self.result.messages)
                self.result.messages.clear()
                if len(loose) >= _LOOSE_BATCH:
                    yield loose
                    loose = []
                continue
            if loose:
                yield loose
                loose = []
            if opcode == OP_CHUNK:
                messages = self._chunk(body, offset - 9 - length)
                if messages:
                    yield messages
                continue
            try:
                _last, done = _walk(head + body, 0, 9 + length, self.result, False, False,
                                    self.wanted)
            except (struct.error, UnicodeDecodeError) as err:
                self._damage(offset - 9 - length, 'record', f'malformed record: {err}')
                continue
            if done:
                self.integrity.ended[name] = True
                break
        if loose:
            yield loose

    def chunk_start_times(self) -> List[int]:
        """Return the first log time of each chunk in file order (heads only; no decompression)."""
        indexes = self._indexed_chunks()
        if indexes is not None:
            return [int(c.message_start_time) for c in indexes]
        out = []
        with open(self.path, 'rb') as stream:
            offset = 8
            stream.seek(offset)
            while True:
                head = stream.read(9)
                if len(head) < 9:
                    break
                opcode, length = _RECORD_HEAD.unpack_from(head, 0)
                if opcode not in _KNOWN_OPCODES or offset + 9 + length > self.size:
                    break
                if opcode == OP_CHUNK:
                    first = stream.read(8)
                    if len(first) == 8:
                        out.append(_U64.unpack_from(first, 0)[0])
                    stream.seek(offset + 9 + length)
                elif opcode in (OP_DATA_END, OP_FOOTER):
                    break
                else:
                    stream.seek(offset + 9 + length)
                offset += 9 + length
        return out


# ---------------------------------------------------------------------------- streaming
@dataclass(frozen=True)
class MessageBatch:
    """
    The messages of one chunk (or of a run of unchunked message records), in file order.

    ``messages`` holds (topic, log_time_ns, data); ``offset`` is the number of file bytes read
    so far and ``size`` the file size, for progress reports; ``publish_ns`` the publish time of
    each message (the writer's source timestamp where the recorder stored one, else its log
    time), in the same order.
    """

    messages: List[Tuple[str, int, bytes]]
    offset: int
    size: int
    publish_ns: List[int] = field(default_factory=list)


#: Unchunked message records handed out per batch by :func:`iter_batches`.
_LOOSE_BATCH = 4096


def iter_batches(path: PathLike, topics: Optional[Iterable[str]] = None,
                 integrity: Optional[Integrity] = None) -> Iterator[MessageBatch]:
    """
    Yield the messages chunk by chunk, in file order, checking every chunk.

    Memory stays bounded by one chunk whatever the length of the bag (:class:`BagStream`).
    Damaged chunks are skipped and recorded in ``integrity`` (pass one to learn what was
    lost). Messages are in file order, which is the recorder's reception order.
    """
    stream = BagStream(path, topics, integrity)
    channels = stream.channels
    for messages in stream:
        yield MessageBatch([(channels[m[0]].topic, m[2], m[4]) for m in messages],
                           stream.offset, stream.size, [m[3] for m in messages])
