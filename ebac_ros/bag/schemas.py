"""
Message definitions for MCAP schemas, as rosbag2 Jazzy writes them.

rosbag2 names a schema by the full type name (``sensor_msgs/msg/JointState``), uses the
``ros2msg`` encoding and stores the root type's ``.msg`` text followed by every dependency, each
after a line of 80 ``=`` and ``MSG: pkg/Type``. The ``.msg`` files are not installed by the ROS
wheels, so the text comes from the Jazzy typestore of ``rosbags`` (which carries the same
definitions, without comments). No rclpy import: this module works where rclpy is blocked.
"""

from functools import lru_cache
from typing import Any

from ebac_ros.core.errors import EbacValueError

SCHEMA_ENCODING = 'ros2msg'
MESSAGE_ENCODING = 'cdr'


@lru_cache(maxsize=1)
def typestore() -> Any:
    """Return the (cached) rosbags typestore of ROS 2 Jazzy."""
    from rosbags.typesys import get_typestore, Stores
    return get_typestore(Stores.ROS2_JAZZY)


def normalize_type_name(type_name: str) -> str:
    """
    Return ``pkg/msg/Type`` for ``pkg/msg/Type``, ``pkg/Type`` or ``pkg.msg.Type``.

    Raises
    ------
    EbacValueError
        When the name does not have the form of a ROS message type.

    """
    parts = type_name.replace('.', '/').strip('/').split('/')
    if len(parts) == 2 and all(parts):
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or not all(parts):
        raise EbacValueError('type_name', f'expected pkg/msg/Type, got {type_name!r}')
    return '/'.join(parts)


def msgdef(type_name: str) -> str:
    """
    Return the ros2msg schema text of ``type_name`` (root type, then its dependencies).

    ``pkg/Type`` and ``pkg/msg/Type`` give the same (cached) text.

    Raises
    ------
    EbacValueError
        When the Jazzy typestore does not know the type.

    """
    return _msgdef(normalize_type_name(type_name))


@lru_cache(maxsize=None)
def _msgdef(name: str) -> str:
    try:
        text, _md5 = typestore().generate_msgdef(name, ros_version=2)
    except Exception as err:  # rosbags raises its own TypesysError (a KeyError for unknown names)
        raise EbacValueError('type_name', f'no message definition known for {name!r}') from err
    return str(text)


@lru_cache(maxsize=None)
def type_hash(type_name: str) -> str:
    """
    Return the ``RIHS01_...`` type description hash, or '' when the type is unknown.

    It equals what rclpy reports in ``TopicEndpointInfo.topic_type_hash`` for the same type
    (both hash the same type description), which rosbag2 stores as ``topic_type_hash``.
    """
    try:
        return str(typestore().hash_rihs01(normalize_type_name(type_name)))
    except Exception:  # unknown type: rosbag2 also writes an empty hash when it has none
        return ''


def is_known(type_name: str) -> bool:
    """Return True when the Jazzy typestore has a definition of ``type_name``."""
    try:
        msgdef(type_name)
    except EbacValueError:
        return False
    return True
