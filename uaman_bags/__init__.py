"""Bags of runs: the rosbag2 files the recorder writes, read back for analysis.

Only the rosbags library, no ROS import: `uaman analyze` and `uaman repair`
work without a ROS installation. A bag is a rosbag2 directory (metadata
version 9, as ROS 2 Jazzy writes it) holding one ``.mcap`` (default) or
``.db3`` file; the messages are the CDR bytes the nodes published, with the
recorder's receive time (ns since the epoch) as log time.

What rosbags writes differently from rosbag2, and what uaman fixes:
``ros_distro`` is ``jazzy`` (rosbags writes ``rosbags``) in metadata.yaml,
in the MCAP ``rosbag2`` metadata record and in the sqlite3 ``schema``
table; MCAP channels carry ``topic_type_hash`` next to
``offered_qos_profiles``, as rosbag2's MCAP plugin writes them. Left as
rosbags writes them: the MCAP header's library string, zero message
sequence numbers and publish time = log time.

While recording, the writer flushes every ``flush_period`` seconds (MCAP:
closes the pending chunk and writes it to the file; sqlite3: commits), so a
recorder killed with SIGKILL loses at most the last period: the file then
has no summary, footer or metadata.yaml, and ``repair`` rewrites what it
holds into a closed bag.
"""

from uaman_bags.layout import CONFIG_TOPIC, STRAYS_KEY, TOPICS, BagError, bag_files, qos, typestore
from uaman_bags.reader import Recording, Stream, in_spans, parse_stray_spans, read_bag
from uaman_bags.repair import repair
from uaman_bags.rosbags_ext import ROS_DISTRO
from uaman_bags.writer import BagWriter

__all__ = ['BagError', 'BagWriter', 'CONFIG_TOPIC', 'ROS_DISTRO', 'Recording', 'STRAYS_KEY', 'Stream',
           'TOPICS', 'bag_files', 'in_spans', 'parse_stray_spans', 'qos', 'read_bag',
           'repair', 'typestore']
