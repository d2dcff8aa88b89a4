"""
Loss counts of a reader, ``/<node>/losses``: what its publishers sent that it did not take.

A DDS writer numbers its samples 1, 2, 3, ... (rclpy's ``publication_sequence_number``): a
reader that takes sample n + k after sample n of a writer missed k - 1, wherever they were lost
(the writer's keep_last history, the transport, the reader's own queue; DDS's sample-lost
count, kept beside, misses the last kind). rclpy 7.1 gives no writer GID, so the numbers count
only while a topic has one publisher (every data topic of the package); samples taken while it
has several are ``unchecked``. Nothing numbers what a writer sent before the first sample
taken from it or after the last. The record is a
``std_msgs/String`` holding YAML like ``~/config``: ``node``, ``sequence``, ``final`` (written
when the reader closes), per topic ``received``, ``missed``, ``dds_lost``, ``unchecked``.
"""

from dataclasses import dataclass
from typing import Any, Dict, List, Mapping, Optional, Tuple

import yaml


def losses_topic(node_name: str) -> str:
    """Return the losses topic of a node: ``/mcap_recorder`` -> ``/mcap_recorder/losses``."""
    return f'{node_name.rstrip("/")}/losses'


class SequenceGaps:
    """
    Count the samples missed on one topic from its writer's sequence numbers.

    Only while the topic has one writer: rclpy 7.1 gives no writer GID, and the numbers of
    several writers (each from 1, joined at different times) cannot be told apart without
    inventing gaps; those samples are counted as ``unchecked`` instead (DDS's own sample-lost
    count still covers them).
    """

    __slots__ = ('_last', '_between', 'received', 'missed', 'unchecked')

    def __init__(self) -> None:
        self._last = 0          # the last number taken from the one writer; 0 = none yet
        self._between = 0       # samples taken without their number since that one
        self.received = 0
        self.missed = 0
        self.unchecked = 0

    def unnumbered(self) -> None:
        """
        Take one sample of the one writer whose number is not known.

        An executor hands its message over without the message info: it is one of the
        numbers between the last one taken and the next, so it fills one of them.
        """
        self.received += 1
        self._between += 1

    def observe(self, sequence: Any, writers: int = 1) -> int:
        """
        Take one sample's sequence number; return how many samples before it were missed.

        ``writers`` is the number of publishers matched now. A sample without a number
        (``None``: an rmw that does not give it) or taken while several publishers are matched
        reveals no gap, and the next one starts the count again; so does a number at or below
        the last (a restarted writer numbers from 1 again).
        """
        self.received += 1
        between, self._between = self._between, 0
        if writers != 1 or not isinstance(sequence, int) or sequence <= 0:
            self.unchecked += 1
            self._last = 0
            return 0
        last, self._last = self._last, sequence
        if last <= 0 or sequence <= last:
            return 0
        gap = max(0, sequence - last - 1 - between)
        self.missed += gap
        return gap


@dataclass(frozen=True)
class TopicLosses:
    """One topic's counts: taken, missed by sequence numbers, lost by DDS's own count."""

    received: int
    missed: int
    dds_lost: int = 0
    #: Samples taken while several publishers were matched (no gap can be told from them).
    unchecked: int = 0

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
        'topics': {topic: {'received': c.received, 'missed': c.missed, 'dds_lost': c.dds_lost,
                           'unchecked': c.unchecked}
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
                dds_lost=int(counts.get('dds_lost', 0)),
                unchecked=int(counts.get('unchecked', 0)))
        return LossRecord(node=str(doc['node']), sequence=int(doc['sequence']),
                          final=bool(doc.get('final', False)), topics=topics)
    except (KeyError, TypeError, AttributeError, ValueError) as err:
        raise ValueError(f'not a loss record ({err})') from err


#: The kinds of :func:`loss_counts`, in their order per topic.
LOSS_KINDS = ('missed (sequence numbers)', 'lost (DDS count)')


def loss_counts(record: Optional[LossRecord]) -> List[Tuple[str, int]]:
    """Return ``(kind, count)`` of each line of :func:`loss_problems`, in the same order."""
    if record is None:
        return []
    counts = []
    for _topic, c in sorted(record.topics.items()):
        counts += [(kind, n) for kind, n in zip(LOSS_KINDS, (c.missed, c.dds_lost)) if n]
    return counts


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
