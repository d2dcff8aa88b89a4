"""
Replay an MCAP bag: node ``/mcap_player``.

``mcap_player BAG [--rate R] [--clock [HZ]] [--loop] [--topics T ...] [--start-delay S]
[--wait-for-subscribers TIMEOUT_S]``

Each recorded message is republished on its topic with its recorded type, as the raw CDR
bytes from the bag (rclpy's ``Publisher.publish`` accepts serialized ``bytes``), at its
recorded log time scaled by ``1/R``, against absolute deadlines so the recorded rate is kept.
With ``--clock`` the bag time is published on /clock at HZ (default 100) per second of
playback, as ``ros2 bag play --clock`` does, so that nodes with ``use_sim_time`` follow the bag
without a /clock message per bag message; a recorded /clock topic is then not replayed. The bag
is streamed chunk by chunk (flat memory; split directories in ``metadata.yaml`` order). The
player stops after the last message, or starts over with ``--loop``.
"""

import argparse
import math
import sys
import threading
import time
from typing import Any, Dict, List, Optional, Sequence

from ebac_ros.bag.reader import bag_files, BagStream
from ebac_ros.core.errors import EbacValueError
from ebac_ros.nodes.message_types import message_class
from ebac_ros.nodes.qos import CLOCK_QOS, playback_qos
from ebac_ros.wire.topics import CLOCK
import rclpy
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.task import Future
from rclpy.utilities import remove_ros_args
from rosgraph_msgs.msg import Clock
import yaml


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    """Parse the non-ROS command line arguments of the player."""
    parser = argparse.ArgumentParser(prog='mcap_player', description=__doc__.split('\n\n')[0])
    parser.add_argument('bag', help='the .mcap file (or rosbag2 directory) to play')
    parser.add_argument('--rate', type=float, default=1.0,
                        help='playback speed factor (2 = twice as fast)')
    parser.add_argument('--clock', nargs='?', type=float, const=100.0, default=None,
                        metavar='HZ', help='publish the bag time on /clock, HZ times per second '
                                           '(default 100)')
    parser.add_argument('--loop', action='store_true', help='start over at the end')
    parser.add_argument('--topics', nargs='+', default=None, help='play only these topics')
    parser.add_argument('--start-delay', type=float, default=1.0,
                        help='seconds to wait for subscribers to match before playing')
    parser.add_argument('--wait-for-subscribers', type=float, default=0.0, metavar='TIMEOUT_S',
                        help='after the start delay, wait up to TIMEOUT_S until every played '
                             'topic (and /clock with --clock) has a subscriber')
    args = parser.parse_args(list(argv))
    if not args.rate > 0.0:
        parser.error(f'--rate must be > 0, got {args.rate}')
    if not args.start_delay >= 0.0:
        parser.error(f'--start-delay must be >= 0, got {args.start_delay}')
    if args.clock is not None and not args.clock > 0.0:
        parser.error(f'--clock must be > 0 Hz, got {args.clock}')
    if not args.wait_for_subscribers >= 0.0:
        parser.error(f'--wait-for-subscribers must be >= 0, got {args.wait_for_subscribers}')
    return args


class McapPlayer(Node):
    """Republish the messages of a bag with their recorded timing."""

    def __init__(self, bag: str, rate: float = 1.0, clock: Optional[float] = None,
                 loop: bool = False, topics: Optional[List[str]] = None,
                 start_delay_s: float = 1.0, wait_for_subscribers_s: float = 0.0,
                 **kwargs: Any) -> None:
        super().__init__('mcap_player', **kwargs)
        if not rate > 0.0:
            raise EbacValueError('rate', f'must be > 0, got {rate}')
        self._rate = float(rate)
        self._loop = bool(loop)
        self._start_delay_s = float(start_delay_s)
        self._wait_for_subscribers_s = float(wait_for_subscribers_s)
        self._publishers_by_topic: Dict[str, Any] = {}
        if clock is True:
            clock = 100.0
        self._clock_hz = float(clock) if clock else 0.0
        self._files = bag_files(bag)
        wanted = None if topics is None else set(topics)
        channels: Dict[int, Any] = {}
        self._played: Dict[str, Dict[int, str]] = {}
        for file in self._files:
            stream = BagStream(file, [])
            if not stream.channels:  # no summary (a killed recorder): find the channels
                for _ in stream:
                    pass
            channels = stream.channels
            schemas = stream.schemas
            played: Dict[int, str] = {}
            for channel_id, channel in channels.items():
                if wanted is not None and channel.topic not in wanted:
                    continue
                if self._clock_hz and channel.topic == CLOCK:
                    continue  # the bag time replaces the recorded clock
                schema = schemas.get(channel.schema_id)
                type_name = schema.name if schema is not None else ''
                if channel.topic not in self._publishers_by_topic:
                    try:
                        msg_type = message_class(type_name)
                    except (ImportError, AttributeError, EbacValueError) as err:
                        self.get_logger().warning(
                            f'Not playing {channel.topic}: no message class for '
                            f'{type_name!r} ({err})')
                        continue
                    try:
                        offered = yaml.safe_load(
                            channel.metadata.get('offered_qos_profiles', '')) or []
                    except yaml.YAMLError:
                        offered = []
                    self._publishers_by_topic[channel.topic] = self.create_publisher(
                        msg_type, channel.topic, playback_qos(offered))
                played[channel_id] = channel.topic
            self._played[str(file)] = played
        self._topics = sorted({t for p in self._played.values() for t in p.values()})
        self._clock_pub = (self.create_publisher(Clock, CLOCK, CLOCK_QOS)
                           if self._clock_hz else None)
        self.finished = Future()
        self._stop = threading.Event()
        self._published = 0
        self._thread = threading.Thread(target=self._play, name='mcap_player', daemon=True)
        self.get_logger().info(
            f'Playing {bag}: {len(self._files)} file(s), {len(self._publishers_by_topic)} '
            f'topics at rate {self._rate:g}'
            + (f' with /clock at {self._clock_hz:g} Hz' if self._clock_hz else '')
            + (' in a loop' if loop else ''))

    @property
    def published(self) -> int:
        """Return the number of messages published so far."""
        return self._published

    def start(self) -> None:
        """Start playing in a background thread."""
        self._thread.start()

    def _play(self) -> None:
        try:
            if self._stop.wait(self._start_delay_s):
                return
            deadline = time.monotonic() + self._wait_for_subscribers_s
            publishers = list(self._publishers_by_topic.values())
            if self._clock_pub is not None:
                publishers.append(self._clock_pub)
            while any(p.get_subscription_count() == 0 for p in publishers):
                if time.monotonic() >= deadline:
                    break
                if self._stop.wait(0.05):
                    return
            while not self._stop.is_set():
                played = self._play_once()
                if not self._loop or not played:
                    break
        except Exception as err:  # a publish after shutdown: stop quietly
            if not self._stop.is_set():
                self.get_logger().error(f'Playback stopped: {err}')
        finally:
            self.finished.set_result(self._published)

    def _messages(self) -> Any:
        """Yield (log_time_ns, topic, data) in file order, each chunk in log-time order."""
        for file in self._files:
            played = self._played[str(file)]
            stream = BagStream(file, None)
            for messages in stream:
                batch = [(m[2], played[m[0]], m[4]) for m in messages if m[0] in played]
                batch.sort(key=lambda event: event[0])
                yield from batch

    def _play_once(self) -> int:
        """Play the bag once; return the number of messages published."""
        first_ns: Optional[int] = None
        start = time.monotonic()
        period_s = 1.0 / self._clock_hz if self._clock_hz else math.inf
        # Clock ticks are counted, not summed: start + tick * period, so that neither the tick
        # times nor the bag times drift by float rounding (monotonic() is large after an uptime
        # of hours: 0.005 s added to 3e4 s a hundred times is off by about 1e-10 s).
        tick = 0
        next_clock = start
        count = 0
        for log_time_ns, topic, data in self._messages():
            if first_ns is None:
                first_ns = log_time_ns
                start = next_clock = time.monotonic()
            due = start + (log_time_ns - first_ns) * 1e-9 / self._rate
            while True:
                now = time.monotonic()
                if self._clock_pub is not None and next_clock <= min(due, now):
                    self._publish_clock(first_ns, tick)
                    tick += 1
                    next_clock = start + tick * period_s
                    continue
                wait = min(due, next_clock) - now
                if wait <= 0.0 and due <= now:
                    break
                if self._stop.wait(max(wait, 0.0)):
                    return count
            if self._stop.is_set():
                return count
            self._publishers_by_topic[topic].publish(data)
            self._published += 1
            count += 1
        return count

    def _publish_clock(self, first_ns: int, tick: int) -> None:
        """Publish the bag time of clock tick ``tick``: ``tick * rate / HZ`` s after the first."""
        stamp = Clock()
        bag_ns = first_ns + int(round(tick * self._rate * 1e9 / self._clock_hz))
        stamp.clock.sec, stamp.clock.nanosec = divmod(bag_ns, 1_000_000_000)
        assert self._clock_pub is not None
        self._clock_pub.publish(stamp)

    def flush(self, timeout_s: float = 2.0) -> None:
        """Let reliable subscribers acknowledge the last messages before the process exits."""
        for publisher in self._publishers_by_topic.values():
            publisher.wait_for_all_acked(Duration(seconds=timeout_s))

    def destroy_node(self) -> None:
        """Stop the playback thread, then destroy the node."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        super().destroy_node()


def main(args: Optional[List[str]] = None) -> None:
    """Play a bag until its end (or forever with --loop, until SIGINT/SIGTERM)."""
    rclpy.init(args=args)
    options = parse_args(remove_ros_args(args if args is not None else sys.argv)[1:])
    try:
        node = McapPlayer(options.bag, options.rate, options.clock, options.loop,
                          options.topics, options.start_delay, options.wait_for_subscribers)
    except EbacValueError as err:
        print(f'mcap_player: {err}', file=sys.stderr)
        rclpy.try_shutdown()
        sys.exit(2)
    try:
        node.start()
        rclpy.spin_until_future_complete(node, node.finished)
        node.flush()
        node.get_logger().info(f'Played {node.published} messages')
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
