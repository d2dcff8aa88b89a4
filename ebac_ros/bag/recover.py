"""
Recover the messages of an MCAP bag whose writer died (SIGKILL, power loss).

A killed recorder leaves the header, its complete chunks (each written to the OS when it was
finished, see :mod:`ebac_ros.bag.writer`) and maybe part of the chunk it was writing, but no
summary. :func:`recover` reads the file record by record, keeps every message of every
complete chunk (and of complete records outside chunks), and writes a new, valid, indexed file
with the same schemas, channels (with their QoS metadata) and metadata records; the
``rosbag2`` metadata record is rewritten for what was recovered.

Command line: ``ebac_recover_bag SRC [DST]`` (DST defaults to ``<SRC stem>_recovered.mcap``).
"""

import argparse
from pathlib import Path
import sys
from typing import Dict, List, Optional, Tuple, Union

from ebac_ros.bag.reader import scan, ScanResult
from ebac_ros.bag.writer import BagWriter
from ebac_ros.core.errors import EbacValueError


def _source_file(src: Path) -> Path:
    """Return the .mcap file of ``src`` (a file, or a rosbag2 directory holding one)."""
    if src.is_dir():
        files = sorted(src.glob('*.mcap'))
        if len(files) != 1:
            raise EbacValueError('src', f'{src} holds {len(files)} .mcap files; name one')
        return files[0]
    if not src.exists():
        raise EbacValueError('src', f'{src} does not exist')
    return src


def default_destination(src: Union[str, Path]) -> Path:
    """Return ``<src stem>_recovered.mcap`` next to ``src``."""
    path = Path(src)
    return path.with_name(f'{path.stem}_recovered.mcap')


def recover(src: Union[str, Path], dst: Union[str, Path], compression: str = 'zstd',
            chunk_size_bytes: int = 1024 * 1024) -> int:
    """
    Write every message of the complete chunks of ``src`` into a new valid bag ``dst``.

    Returns
    -------
    int
        The number of messages recovered.

    Raises
    ------
    EbacValueError
        When ``src`` is not an MCAP file or ``dst`` exists.

    """
    return _recover(src, dst, compression, chunk_size_bytes)[0]


def _recover(src: Union[str, Path], dst: Union[str, Path], compression: str,
             chunk_size_bytes: int) -> Tuple[int, ScanResult]:
    source = _source_file(Path(src))
    result = scan(source)
    writer = BagWriter(dst, compression=compression, chunk_size_bytes=chunk_size_bytes)
    try:
        for name, entries in result.metadata:
            if name != 'rosbag2':  # rewritten by close() with the recovered counts
                writer.add_metadata(name, entries)
        topic_of: Dict[int, str] = {}
        for channel_id, channel in sorted(result.channels.items()):
            schema = result.schemas.get(channel.schema_id)
            if channel.topic in topic_of.values():
                # BagWriter keeps one channel per topic (as rosbag2 does); a second channel of
                # the same topic (another type) cannot be copied and its messages are skipped
                continue
            writer.add_channel(
                channel.topic,
                schema.name if schema is not None else '',
                schema.encoding if schema is not None else '',
                schema.data if schema is not None else b'',
                channel.metadata, channel.message_encoding)
            topic_of[channel_id] = channel.topic
        count = 0
        for channel_id, sequence, log_time, publish_time, data in result.messages:
            topic = topic_of.get(channel_id)
            if topic is None:
                continue
            writer.write(topic, data, log_time, publish_time, sequence)
            count += 1
    finally:
        writer.close()
    return count, result


def main(argv: Optional[List[str]] = None) -> int:
    """Command line: ``ebac_recover_bag SRC [DST] [--force]``."""
    parser = argparse.ArgumentParser(
        prog='ebac_recover_bag',
        description='Recover the complete chunks of a truncated MCAP bag into a valid bag.')
    parser.add_argument('src', type=Path, help='truncated .mcap file (or rosbag2 directory)')
    parser.add_argument('dst', type=Path, nargs='?', default=None,
                        help='output .mcap (default: <SRC stem>_recovered.mcap)')
    parser.add_argument('--force', action='store_true', help='overwrite DST if it exists')
    args = parser.parse_args(argv)
    try:
        source = _source_file(args.src)
        dst = args.dst if args.dst is not None else default_destination(source)
        if args.force and dst.exists() and dst.resolve() != source.resolve():
            dst.unlink()
        count, result = _recover(source, dst, 'zstd', 1024 * 1024)
    except (EbacValueError, OSError) as err:
        print(f'ebac_recover_bag: {err}', file=sys.stderr)
        return 1
    state = 'complete file' if result.complete else 'truncated file'
    print(f'Recovered {count} messages from {result.complete_chunks} complete chunks '
          f'({result.dropped_chunks} incomplete chunk(s) dropped; {state}) to {dst}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
