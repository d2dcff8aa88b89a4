"""
Loss counts of a reader, ``/<node>/losses``: what its publishers sent that it did not take.

A DDS writer numbers its samples 1, 2, 3, ... (rclpy's ``publication_sequence_number``): a
reader that takes sample n + k after sample n of a writer missed k - 1, wherever they were lost
(the writer's keep_last history, the transport, the reader's own queue; DDS's sample-lost
count, kept beside, misses the last kind). rclpy 7.1 gives no writer GID, so several publishers
on one topic are told apart by their numbering (:class:`SequenceGaps`): exact for one
publisher, and for several while their numbers do not cross. Nothing numbers what a writer
sent before the first sample taken from it or after the last. The record is a
``std_msgs/String`` holding YAML like ``~/config``: ``node``, ``sequence``, ``final`` (written
when the reader closes) and per topic ``received``, ``missed``, ``dds_lost``. See docs/bag.md.
"""

from dataclasses import dataclass
from typing import Any, Dict, List, Mapping, Optional

import yaml

#: Streams kept per topic; the least recently continued one is forgotten beyond this.
MAX_STREAMS = 64


def losses_topic(node_name: str) -> str:
    """Return the losses topic of a node: ``/mcap_recorder`` -> ``/mcap_recorder/losses``."""
    return f'{node_name.rstrip("/")}/losses'


class SequenceGaps:
    """Count the samples missed on one topic from the writers' sequence numbers."""

    __slots__ = ('_streams', 'received', 'missed')

    def __init__(self) -> None:
        # The last sequence number of each stream (one per writer), most recent last.
        self._streams: List[int] = []
        self.received = 0
        self.missed = 0

    def observe(self, sequence: Any) -> int:
        """
        Take one sample's sequence number; return how many samples before it were missed.

        A sample without a number (``None``: an rmw that does not give it) is counted as
        received and can reveal no gap.
        """
        self.received += 1
        if not isinstance(sequence, int) or sequence <= 0:
            return 0
        streams = self._streams
        best = -1
        for index, last in enumerate(streams):
            if last < sequence and (best < 0 or last > streams[best]):
                best = index
        gap = 0
        if best >= 0:
            gap = sequence - streams[best] - 1
            del streams[best]
        elif len(streams) >= MAX_STREAMS:
            del streams[0]
        streams.append(sequence)
        self.missed += gap
        return gap

    @property
    def streams(self) -> int:
        """Return the number of writers seen (streams kept)."""
        return len(self._streams)


@dataclass(frozen=True)
class TopicLosses:
    """One topic's counts: taken, missed by sequence numbers, lost by DDS's own count."""

    received: int
    missed: int
    dds_lost: int = 0

    @property
    def lossy(self) -> bool:
        """Return True when something was lost by either count."""
        return self.missed > 0 or self.dds_lost > 0


@dataclass(frozen=True)
class LossRecord:
    """The loss counts of one reader node at one moment (``final``: when it closed)."""

    node: str
    sequence: int
    final: bool
    topics: Dict[str, TopicLosses]


def losses_text(record: LossRecord) -> str:
    """Return the YAML text of a record (the ``data`` of its ``std_msgs/String``)."""
    return yaml.safe_dump({
        'node': record.node, 'sequence': record.sequence, 'final': record.final,
        'topics': {topic: {'received': c.received, 'missed': c.missed, 'dds_lost': c.dds_lost}
                   for topic, c in record.topics.items()}}, sort_keys=True)


def parse_losses(text: str) -> LossRecord:
    """Parse a record's YAML text; ValueError when it is not one."""
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise ValueError(f'not YAML: {err}') from err
    if not isinstance(doc, Mapping) or not isinstance(doc.get('topics'), Mapping):
        raise ValueError('not a loss record (no topics mapping)')
    topics: Dict[str, TopicLosses] = {}
    try:
        for topic, counts in doc['topics'].items():
            topics[str(topic)] = TopicLosses(
                received=int(counts['received']), missed=int(counts['missed']),
                dds_lost=int(counts.get('dds_lost', 0)))
        return LossRecord(node=str(doc['node']), sequence=int(doc['sequence']),
                          final=bool(doc.get('final', False)), topics=topics)
    except (KeyError, TypeError, AttributeError, ValueError) as err:
        raise ValueError(f'not a loss record ({err})') from err


def loss_problems(record: Optional[LossRecord]) -> List[str]:
    """Return one line per nonzero count of a record, naming the node and the topic."""
    if record is None:
        return []
    lines = []
    for topic, counts in sorted(record.topics.items()):
        if counts.missed:
            lines.append(f'{record.node} missed {counts.missed} message(s) on {topic} '
                         f'(sequence numbers; {counts.received} taken)')
        if counts.dds_lost:
            lines.append(f'{record.node}: DDS reports {counts.dds_lost} sample(s) lost on '
                         f'{topic}')
    return lines
