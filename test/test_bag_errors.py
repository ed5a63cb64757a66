"""Bad input: each case is a typed BagError or a partial session with warnings."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Reader, StoragePlugin, Writer

from bag_sessions import make_session, same_array, SUBJECT_YAML, write_raw_bag
from handtrack_ros.core.model import SEG_INDEX, SEGMENTS
from handtrack_ros.io import (BagContentError, BagCorruptError, BagError, NotABagError,
                              read_session, write_session)


def copy_bag(src: Path, dst: Path, skip=lambda topic: False) -> None:
    """Copy a bag topic by topic (definitions included), leaving out topics ``skip`` picks."""
    with Reader(src) as reader, Writer(dst, version=9,
                                       storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {}
        for c in reader.connections:
            if not skip(c.topic):
                conns[c.id] = writer.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data,
                                                    rihs01=c.digest)
        for c, stamp, raw in reader.messages(connections=[c for c in reader.connections
                                                          if c.id in conns]):
            writer.write(conns[c.id], stamp, raw)


@pytest.fixture(scope='module')
def session():
    return make_session(n=200)


@pytest.fixture(scope='module')
def bag(session, tmp_path_factory):
    return write_session(session, tmp_path_factory.mktemp('bags') / 'good')


def test_missing_segment_topics(session, bag, tmp_path):
    out = tmp_path / 'no_f2p'
    copy_bag(bag, out, skip=lambda t: t.startswith('f2p/'))
    s = read_session(out)
    j = SEG_INDEX['F2p']
    assert not s.imu.present[:, j].any()
    assert not s.imu.gyr[:, j].any() and not s.imu.acc[:, j].any()
    others = [k for k in range(len(SEGMENTS)) if k != j]
    assert same_array(s.imu.gyr[:, others], session.imu.gyr[:, others])
    assert s.meta['bag_report']['missing_segments'] == ['F2p']
    assert any('F2p' in w and 'f2p/imu/data_raw' in w for w in s.meta['warnings'])
    with pytest.raises(BagContentError, match='strict.*F2p'):
        read_session(out, strict=True)


def test_gap_in_a_session(tmp_path):
    t = np.r_[np.arange(150), np.arange(200, 350)] / 100.0   # no samples in (1.49, 2.0) s
    s = make_session(n=300, t=t, truth=False)
    back = read_session(write_session(s, tmp_path / 'gap'))
    assert same_array(back.imu.t, t)          # rows absent, nothing filled in
    gaps = back.meta['bag_report']['gaps']
    assert len(gaps) == 1
    assert gaps[0][0] == pytest.approx(1.49) and gaps[0][1] == pytest.approx(2.0)
    assert gaps[0][2] == 50
    assert any('time gap' in w and '1.490000' in w for w in back.meta['warnings'])


def test_gap_in_a_raw_bag(tmp_path):
    write_raw_bag(tmp_path / 'raw', ('hand', 'F1p', 'F2p'), n=100, gap=(40, 60))
    s = read_session(tmp_path / 'raw', subject=SUBJECT_YAML)
    assert len(s.imu) == 80
    assert s.imu.present[:, [SEG_INDEX['hand'], SEG_INDEX['F1p']]].all()
    (gap,) = s.meta['bag_report']['gaps']
    assert gap[1] - gap[0] == pytest.approx(0.21, abs=0.003) and gap[2] == 20


@pytest.mark.parametrize('fraction', [0.5, 0.8])
def test_truncated_mcap_recovers_prefix(session, bag, tmp_path, fraction):
    out = tmp_path / 'cut'
    copy_bag(bag, out)      # same content, rosbags chunking
    mcap = out / 'cut.mcap'
    data = mcap.read_bytes()
    mcap.write_bytes(data[:int(len(data) * fraction)])
    s = read_session(out)
    assert s.meta['bag_report']['recovered']
    assert any('damaged' in w and 'cut.mcap' in w for w in s.meta['warnings'])
    n = len(s.imu)
    assert 0 < n < len(session.imu)
    assert same_array(s.imu.t, session.imu.t[:n])
    # the last recovered row may be partial (the chunk ended inside it); all before are exact
    assert same_array(s.imu.gyr[:n - 1], session.imu.gyr[:n - 1])
    assert same_array(s.imu.present[:n - 1], session.imu.present[:n - 1])
    assert s.subject == session.subject


def test_truncated_mcap_without_data(bag, tmp_path):
    out = tmp_path / 'cut'
    copy_bag(bag, out)
    mcap = out / 'cut.mcap'
    mcap.write_bytes(mcap.read_bytes()[:200])
    with pytest.raises(BagCorruptError) as info:
        read_session(out)
    assert str(out) in str(info.value) and 'cut.mcap' in str(info.value)


def _chunk_offsets(mcap: Path) -> list[int]:
    from handtrack_ros.io.mcap_io import read_index
    with open(mcap, 'rb') as fh:
        return [c.chunk_start_offset for c in read_index(fh).chunks]


def test_damaged_mcap_chunk(session, bag, tmp_path):
    out = tmp_path / 'bad'
    copy_bag(bag, out)
    mcap = out / 'bad.mcap'
    offsets = _chunk_offsets(mcap)
    assert len(offsets) >= 2
    data = bytearray(mcap.read_bytes())
    # chunk record: opcode u8, length u64, start/end time, size u64, crc u32, compression
    # string (u32 length, '' here), records length u64, records; break the length of the
    # first record inside the second chunk
    first = offsets[1] + 1 + 8 + 8 + 8 + 8 + 4 + 4 + 8
    data[first + 1:first + 9] = b'\xff' * 8
    mcap.write_bytes(bytes(data))
    s = read_session(out)
    assert s.meta['bag_report']['recovered']
    assert any('damaged' in w for w in s.meta['warnings'])
    n = len(s.imu)
    assert same_array(s.imu.t, session.imu.t[:n])
    assert same_array(s.imu.gyr[:n - 1], session.imu.gyr[:n - 1])


def test_damaged_mcap_footer(session, bag, tmp_path):
    out = tmp_path / 'foot'
    copy_bag(bag, out)
    mcap = out / 'foot.mcap'
    data = bytearray(mcap.read_bytes())
    data[-20:] = b'\0' * 20
    mcap.write_bytes(bytes(data))
    s = read_session(out)
    assert s.meta['bag_report']['recovered']
    assert same_array(s.imu.gyr, session.imu.gyr) and same_array(s.imu.t, session.imu.t)


def test_non_finite_imu_values_are_reported(tmp_path):
    s = make_session(n=40, truth=False)
    s.imu.gyr[5, SEG_INDEX['F1p'], 1] = np.nan
    back = read_session(write_session(s, tmp_path / 'nan'))
    assert same_array(back.imu.gyr, s.imu.gyr)
    assert any('F1p' in w and 'non-finite' in w for w in back.meta['warnings'])


def test_truncated_sqlite3(session, tmp_path):
    path = write_session(session, tmp_path / 'db', storage='sqlite3')
    db = path / 'db.db3'
    db.write_bytes(db.read_bytes()[:len(db.read_bytes()) // 3])
    with pytest.raises(BagCorruptError) as info:
        read_session(path)
    assert str(path) in str(info.value)


def test_not_a_bag(tmp_path):
    with pytest.raises(NotABagError, match='no such file'):
        read_session(tmp_path / 'missing')
    empty = tmp_path / 'empty'
    empty.mkdir()
    with pytest.raises(NotABagError, match='no metadata.yaml'):
        read_session(empty)
    text = tmp_path / 'notes.txt'
    text.write_text('hello')
    with pytest.raises(NotABagError, match='not a rosbag2'):
        read_session(text)
    fake = tmp_path / 'fake.mcap'
    fake.write_bytes(b'not an mcap file at all')
    with pytest.raises(BagCorruptError, match='fake.mcap'):
        read_session(fake)
    assert issubclass(NotABagError, BagError) and issubclass(BagCorruptError, BagError)


def test_broken_metadata_yaml_falls_back_to_storage_file(session, bag, tmp_path):
    out = tmp_path / 'meta'
    copy_bag(bag, out)
    (out / 'metadata.yaml').write_text('rosbag2_bagfile_information: [')
    s = read_session(out)
    assert same_array(s.imu.gyr, session.imu.gyr)
    assert s.meta['warnings']          # reported, not silent
    (out / 'metadata.yaml').unlink()
    s = read_session(out)
    assert any('no metadata.yaml' in w for w in s.meta['warnings'])
    s = read_session(out / 'meta.mcap')   # the storage file itself
    assert same_array(s.imu.acc, session.imu.acc)


def test_bag_without_imu_topics(bag, tmp_path):
    out = tmp_path / 'noimu'
    copy_bag(bag, out, skip=lambda t: '/imu/' in t)
    with pytest.raises(BagContentError, match='imu/data_raw'):
        read_session(out)


def test_several_namespaces(tmp_path):
    from rosbags.rosbag2 import Reader as R
    a, b = tmp_path / 'a', tmp_path / 'b'
    write_raw_bag(a, ('hand',), n=20, namespace='left')
    write_raw_bag(b, ('hand',), n=20, namespace='right', seed=9)
    both = tmp_path / 'both'
    with R(a) as ra, R(b) as rb, Writer(both, version=9,
                                        storage_plugin=StoragePlugin.MCAP) as w:
        for r in (ra, rb):
            conns = {c.id: w.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data,
                                            rihs01=c.digest) for c in r.connections}
            for c, stamp, raw in r.messages():
                w.write(conns[c.id], stamp, raw)
    with pytest.raises(BagContentError, match='namespace'):
        read_session(both, subject=SUBJECT_YAML)
    s = read_session(both, subject=SUBJECT_YAML, namespace='right')
    assert s.meta['bag_report']['namespace'] == 'right'
    with pytest.raises(BagContentError, match='middle'):
        read_session(both, subject=SUBJECT_YAML, namespace='middle')


def test_command_line_inspection(bag, tmp_path, capsys):
    from handtrack_ros.io.__main__ import main
    assert main([str(bag)]) == 0
    out = capsys.readouterr().out
    assert 'session/subject' in out and 'handtrack_ros/msg/SubjectMeasurements' in out
    assert 'session: 200 rows' in out
    assert main([str(tmp_path / 'missing')]) == 1
    assert 'no such file' in capsys.readouterr().err
