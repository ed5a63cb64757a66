"""Rewrite a cut-off, damaged or unclosed bag as a complete rosbag2 bag.

A recording whose recorder was killed has no ``metadata.yaml`` (and, for MCAP, no summary
and footer; for sqlite3, its last commits may still sit in the ``-wal`` file). This
package's readers take such a bag as it is; other tools (``ros2 bag play``, Foxglove) may
not. :func:`recover_bag` reads it through :class:`~handtrack_ros.io.bag.BagMessages` (intact
MCAP chunks, damaged ones skipped; the committed sqlite3 data) and writes every readable
message to a new bag with its metadata, leaving the original untouched::

    python -m handtrack_ros.io --recover fixed_bag crashed_bag
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from rosbags.rosbag2 import WriterError
from rosbags.typesys import get_types_from_msg, get_typestore, Stores, TypesysError

from .bag import BagError, BagExistsError, BagMessages, LATCHED_QOS, STORAGES
from .msgs import typestore
from .storage import BagWriter

__all__ = ['recover_bag']


def _type_source(msgtype: str, msgdef: str) -> Any:
    """A typestore that knows ``msgtype``: from the bag's own definition, else ours."""
    if msgdef.strip():
        try:
            ts = get_typestore(Stores.EMPTY)
            ts.register(get_types_from_msg(msgdef, msgtype))
            return ts
        except (TypesysError, ValueError, KeyError):
            pass
    ours = typestore()
    return ours if msgtype in ours.types else None


def recover_bag(path: str | Path, out: str | Path, storage: str | None = None
                ) -> dict[str, Any]:
    """Copy every readable message of the bag at ``path`` into a new bag at ``out``.

    ``storage`` ('mcap' or 'sqlite3') defaults to the source's. Returns ``{'messages':
    {topic: count}, 'skipped_topics': {topic: reason}, 'warnings': [...]}``. Raises
    :class:`BagError` subclasses for an unreadable source or an ``out`` that exists.
    """
    out = Path(out)
    if out.exists() or out.is_symlink():
        raise BagExistsError(out, 'exists already; choose a new path for the recovered bag')
    with BagMessages(path) as bag:
        storage = storage or bag.storage
        if storage not in STORAGES:
            raise ValueError(f'storage: expected one of {sorted(STORAGES)}, got {storage!r}')
        src = bag._src
        writer = BagWriter(out, version=9, storage_plugin=STORAGES[storage])
        counts: dict[str, int] = {}
        skipped: dict[str, str] = {}
        try:
            writer.open()
            conns = {}
            for name, topic in sorted(src.topics.items()):
                ts = _type_source(topic.msgtype, topic.msgdef)
                if ts is None:
                    skipped[name] = f'{topic.msgtype}: no readable definition'
                    continue
                qos = [LATCHED_QOS] if topic.latched else None
                kwargs = {'offered_qos_profiles': qos} if qos else {}
                conns[name] = writer.add_connection(name, topic.msgtype, typestore=ts,
                                                    **kwargs)
                counts[name] = 0
            for name, t_ns, data in bag.messages(set(conns)):
                writer.write(conns[name], t_ns, data)
                counts[name] += 1
            writer.close()
        except (WriterError, OSError) as exc:
            raise BagError(out, f'writing the recovered bag failed: {exc}') from None
        warnings = list(bag.warnings)
    return {'messages': counts, 'skipped_topics': skipped, 'warnings': warnings}
