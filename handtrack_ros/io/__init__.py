"""Session I/O: self-describing rosbag2 sessions and .npz session files."""
from .bag import (bag_info, BagContentError, BagCorruptError, BagError, BagExistsError,
                  BagMessages, NotABagError, quantise_time, read_session, write_session)
from .msgs import typestore

__all__ = ['write_session', 'read_session', 'bag_info', 'BagMessages', 'quantise_time',
           'typestore', 'BagError', 'NotABagError', 'BagCorruptError', 'BagContentError',
           'BagExistsError']
