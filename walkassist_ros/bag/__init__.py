"""rosbag2-compatible MCAP bags: write as ``ros2 bag record -s mcap`` does on Jazzy; read, check, recover, convert.

The format and the commands are described in docs/bags.md.
"""

from __future__ import annotations

from .cdr import cdr_length, trim
from .check import BagCheck, check_bag
from .convert import ConvertResult, convert
from .errors import BagError, ReaderError, WriterError
from .metadata import BagMetadata, TopicInfo, parse_metadata
from .msgdefs import message_definition, normalize_type, type_hash
from .reader import BagInfo, BagMessage, Reader, TopicSummary, format_info, format_ns, info, message_class
from .recover import RecoverResult, recover
from .writer import Topic, Writer

__all__ = [
    'BagCheck', 'BagError', 'BagInfo', 'BagMessage', 'BagMetadata', 'ConvertResult', 'ReaderError', 'Reader',
    'RecoverResult', 'Topic', 'TopicInfo', 'TopicSummary', 'Writer', 'WriterError', 'cdr_length', 'check_bag',
    'convert', 'format_info', 'format_ns', 'info', 'message_class', 'message_definition', 'normalize_type',
    'parse_metadata', 'recover', 'trim', 'type_hash',
]
