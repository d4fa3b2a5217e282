"""What a uaman bag is: its topics and their types, the storages, QoS profiles, the errors.

The storages are uaman_config.params.BAG_STORAGES (the recorder's ``storage``
choices, ``uaman run --storage``); ``STORAGES`` maps each to its rosbags plugin.
"""

from __future__ import annotations

import functools
from pathlib import Path

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin
from rosbags.typesys import Stores, get_typestore

from uaman_config.params import BAG_STORAGES

__all__ = ['BagError', 'CONFIG_TOPIC', 'STORAGES', 'STRAYS_KEY', 'SUFFIX', 'TOPICS', 'bag_files', 'qos',
           'storage_of', 'typestore']

STORAGES = {name: StoragePlugin[name.upper()] for name in BAG_STORAGES}
SUFFIX = {'mcap': '.mcap', 'sqlite3': '.db3'}
CONFIG_TOPIC = '/uaman/config'
"""std_msgs/String, one message: JSON of the run's configuration (see the recorder)."""
STRAYS_KEY = 'uaman.strays'
"""custom_data key: JSON {role: [[first_ns, last_ns], ...]}, the receive times of the spans of
messages the recorder took while another endpoint published on the role's topic."""

TOPICS: dict[str, str] = {
    'state': 'sensor_msgs/msg/JointState',
    'reference': 'sensor_msgs/msg/JointState',
    'torque': 'std_msgs/msg/Float64',
    'switch_torque': 'std_msgs/msg/Float64',
    '/clock': 'rosgraph_msgs/msg/Clock',
    '/parameter_events': 'rcl_interfaces/msg/ParameterEvent',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
}
"""What the recorder subscribes to: topic (relative names as the nodes use them) -> type."""

_INFINITE = QosTime(9223372036, 854775807)  # RMW_DURATION_INFINITE, as rosbag2 writes it


@functools.cache
def typestore():
    """Return the ROS 2 Jazzy message definitions of rosbags (hashes equal rclpy's)."""
    return get_typestore(Stores.ROS2_JAZZY)


class BagError(ValueError):
    """A bag cannot be read or analysed; the message says which and why."""


def qos(*, reliable: bool = True, transient_local: bool = False, depth: int = 0,
        keep_all: bool = False) -> Qos:
    """Build a QoS profile for offered_qos_profiles (durations infinite)."""
    return Qos(QosHistory.KEEP_ALL if keep_all else QosHistory.KEEP_LAST, depth,
               QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
               QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
               _INFINITE, _INFINITE, QosLiveliness.AUTOMATIC, _INFINITE, False)


def bag_files(path: Path) -> list[Path]:
    """Return the storage files of a bag directory; BagError names one that is not a regular file."""
    files = sorted(f for suffix in SUFFIX.values() for f in path.glob('*' + suffix))
    for f in files:
        if not f.is_file():
            kind = 'a directory' if f.is_dir() else 'not a regular file'
            raise BagError(f'{f}: the bag\'s storage file is {kind}; a bag holds one regular '
                           '.mcap or .db3 file')
    return files


def storage_of(file: Path) -> str | None:
    """Return the storage of a bag's file by its suffix (``.mcap``: mcap, ``.db3``: sqlite3), else None."""
    return next((name for name, suffix in SUFFIX.items() if file.suffix == suffix), None)
