"""Recordings under faults: a killed recorder, damaged MCAP chunks, bad bag inputs of every
kind for every command-line tool, bag-named message types, overwrite of foreign folders.

The crash test is real DDS (domains 65 and 66): a publisher in this process, the
``bag_record`` node in its own process, SIGKILL after a known time.
"""
from __future__ import annotations

import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from bag_sessions import make_session, same_array, SUBJECT_YAML
from handtrack_ros.core.model import SEG_INDEX
from handtrack_ros.io import (BagExistsError, BagMessages, read_session, write_session)
from handtrack_ros.tools.live_chain import LiveChain, ros_env

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable

CRASH_SEGMENTS = ('forearm', 'hand', 'F1p', 'F2p', 'F3p', 'F5d')
CRASH_RATE = 100.0            # Hz per segment
CRASH_AFTER = 2.5             # s of publishing before the recorder is killed (plus 0-0.5 s
                              # at random, so that the kill falls anywhere between flushes)
MAX_LOST = 1.5                # s of data a killed recording may lose
T0_NS = 1_750_000_000_000_000_000


class _Publisher:
    """Raw IMU topics from this process: message k of segment j carries gyr (k, j, 0.25)
    and stamp T0 + k / rate."""

    def __init__(self, domain: int) -> None:
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        import rclpy
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import Imu
        self._rclpy = rclpy
        self.Imu = Imu
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node('crash_test_publisher', namespace='/hand',
                                      context=self.context)
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.pubs = [self.node.create_publisher(Imu, f'{s.lower()}/imu/data_raw', qos)
                     for s in CRASH_SEGMENTS]
        self.sent_at: list[float] = []      # wall time (time.time()) of tick k

    def matched(self) -> bool:
        return all(p.get_subscription_count() > 0 for p in self.pubs)

    def tick(self, k: int) -> None:
        stamp = T0_NS + int(round(k * 1e9 / CRASH_RATE))
        for j, pub in enumerate(self.pubs):
            m = self.Imu()
            m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
            m.header.frame_id = CRASH_SEGMENTS[j].lower()
            m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = \
                float(k), float(j), 0.25
            m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = \
                0.0, 0.0, 9.81
            pub.publish(m)
        self.sent_at.append(time.time())

    def close(self) -> None:
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_killed_recorder_keeps_all_but_the_last_second(tmp_path, storage):
    domain = 65 if storage == 'mcap' else 66
    out = tmp_path / 'rec'
    pub = _Publisher(domain)
    try:
        with LiveChain(domain, tmp_path / 'logs') as chain:
            proc = chain.start('bag_record', [PY, '-m', 'handtrack_ros.nodes.bag_record',
                                              str(out), '--storage', storage,
                                              '--namespace', '/hand'])
            end = time.monotonic() + 30.0
            while not pub.matched() and time.monotonic() < end and proc.poll() is None:
                time.sleep(0.05)
            assert pub.matched(), chain.log('bag_record')
            time.sleep(0.5)
            crash_after = CRASH_AFTER + np.random.default_rng().uniform(0.0, 0.5)
            start = time.monotonic()
            k = 0
            while True:
                due = start + k / CRASH_RATE
                now = time.monotonic()
                if now < due:
                    time.sleep(due - now)
                if now - start >= crash_after:
                    break
                pub.tick(k)
                k += 1
            killed_at = time.time()
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
            assert proc.returncode == -signal.SIGKILL
    finally:
        pub.close()
    published = k
    assert not (out / 'metadata.yaml').exists()      # the recorder never closed the bag

    # every topic in the bag in log-time order, each message's stamp once and increasing
    with BagMessages(out) as bag:
        per_topic: dict[str, list[int]] = {}
        for topic, _, data in bag.messages():
            per_topic.setdefault(topic, []).append(bytes(data))
    s = read_session(out, subject=SUBJECT_YAML)
    kept = []
    for j, seg in enumerate(CRASH_SEGMENTS):
        col = SEG_INDEX[seg]
        rows = np.flatnonzero(s.imu.present[:, col])
        ks = s.imu.gyr[rows, col, 0]
        n = len(ks)
        kept.append(n)
        # a prefix of what was published, in order, unchanged
        assert same_array(ks, np.arange(n, dtype=float)), seg
        assert np.all(s.imu.gyr[rows, col, 1] == j) and np.all(s.imu.gyr[rows, col, 2] == 0.25)
        assert np.all(s.imu.acc[rows, col] == [0.0, 0.0, 9.81])
        assert len(per_topic[f'/hand/{seg.lower()}/imu/data_raw']) == n
    np.testing.assert_array_equal(s.imu.t, np.arange(len(s.imu)) / CRASH_RATE)
    first_lost = min(kept)
    lost_s = killed_at - pub.sent_at[first_lost] if first_lost < published else 0.0
    print(f'\n{storage}: published {published} x {len(CRASH_SEGMENTS)} messages in '
          f'{crash_after:.3f} s, recovered {sum(kept)} ({min(kept)}..{max(kept)} per topic), '
          f'lost the last {lost_s:.3f} s')
    assert first_lost > 0
    assert lost_s <= MAX_LOST, (published, kept, lost_s)
    assert any('not closed' in w or 'damaged' in w or 'no metadata.yaml' in w
               for w in s.meta['warnings'])


# ---------------------------------------------------------------------- damaged MCAP chunks
def _chunks(mcap: Path) -> list:
    """The chunk indexes of an MCAP file in file order, each with ``channel_count``
    (messages per channel, from its message index records)."""
    from handtrack_ros.io.mcap_io import message_counts, read_index
    with open(mcap, 'rb') as fh:
        chunks = read_index(fh).chunks
        for c in chunks:
            c.channel_count = message_counts(fh, c)
    return chunks


def test_damaged_chunk_is_skipped_and_reported(tmp_path):
    session = make_session(n=1000)
    path = write_session(session, tmp_path / 'crc')
    mcap = path / 'crc.mcap'
    chunks = _chunks(mcap)
    assert len(chunks) >= 4
    bad = chunks[2]
    data = bytearray(mcap.read_bytes())
    # chunk record: opcode, length, start/end time, size, crc, compression '', records
    # length, records: flip bytes in the middle of its records (message payloads)
    rec0 = bad.chunk_start_offset + 1 + 8 + 8 + 8 + 8 + 4 + 4 + 8
    mid = rec0 + bad.uncompressed_size // 2
    for off in range(mid, mid + 64, 8):
        data[off] ^= 0x5A
    mcap.write_bytes(bytes(data))

    s = read_session(path)
    report = s.meta['bag_report']
    assert report['damaged_chunks'] == 1
    n_bad = sum(bad.channel_count.values())
    assert report['damaged_messages'] == n_bad
    note = [w for w in s.meta['warnings'] if f'chunk at byte {bad.chunk_start_offset}' in w]
    assert len(note) == 1 and f'{n_bad} messages' in note[0] and 'skipped' in note[0]
    assert f'{bad.message_start_time / 1e9:.6f}' in note[0]
    # no row inside the damaged chunk's time range (its first and last rows are shared
    # with the neighbouring chunks), every other row exactly as written
    stamps = np.round(session.imu.t * 1e9).astype(np.int64) + session.meta['start_time_ns']
    inside = (stamps > bad.message_start_time) & (stamps < bad.message_end_time)
    assert inside.sum() > 50
    got = np.round(s.imu.t * 1e9).astype(np.int64) + s.meta['start_time_ns']
    assert not np.isin(got, stamps[inside]).any()
    rows = np.searchsorted(stamps, got)
    assert same_array(stamps[rows], got)
    keep = s.imu.present
    assert same_array(s.imu.gyr[keep], session.imu.gyr[rows][keep])
    assert same_array(s.imu.acc[keep], session.imu.acc[rows][keep])
    # rows outside the damaged chunk's range are all there (a row straddling a chunk
    # boundary may have lost the segments that were in the damaged chunk)
    outside = ~inside
    assert np.isin(stamps[outside], got).sum() >= outside.sum() - 2
    # the replay path skips the same messages
    with BagMessages(path) as bag:
        times = [t for _, t, _ in bag.messages()]
    assert not any(bad.message_start_time < t < bad.message_end_time for t in times)
    assert len(times) == sum(c for ch in chunks for c in ch.channel_count.values()) - n_bad
    assert any('damaged' in w for w in bag.warnings)


def test_written_chunks_carry_a_crc(tmp_path):
    import struct
    from zlib import crc32
    path = write_session(make_session(n=300), tmp_path / 'c')
    data = (path / 'c.mcap').read_bytes()
    for c in _chunks(path / 'c.mcap'):
        head = c.chunk_start_offset + 9
        size, crc = struct.unpack_from('<QI', data, head + 16)
        rec0 = head + 8 + 8 + 8 + 4 + 4 + 8
        assert crc != 0 and crc == crc32(data[rec0:rec0 + size])
    assert read_session(path).meta['bag_report']['chunks_without_crc'] == 0
    # a bag from plain rosbags (CRC 0: "not computed") is read, and counted as unchecked
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer
    plain = tmp_path / 'plain'
    with Reader(path) as r, Writer(plain, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {c.id: w.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data,
                                        rihs01=c.digest) for c in r.connections}
        for c, stamp, raw in r.messages():
            w.write(conns[c.id], stamp, raw)
    assert read_session(plain).meta['bag_report']['chunks_without_crc'] > 0


# ---------------------------------------------------------------------- one-line errors
@pytest.fixture(scope='module')
def bad_inputs(tmp_path_factory):
    d = tmp_path_factory.mktemp('bad')
    (d / 'eight.mcap').write_bytes(b'\x89MCAP0\r\n')
    (d / 'empty.mcap').write_bytes(b'')
    (d / 'nometa').mkdir()
    (d / 'nometa' / 'notes.txt').write_text('no bag here')
    (d / 'garbage').mkdir()
    (d / 'garbage' / 'metadata.yaml').write_text('rosbag2_bagfile_information: {[: ]\n')
    db = write_session(make_session(n=100, truth=False), d / 'truncated', storage='sqlite3')
    f = db / 'truncated.db3'
    f.write_bytes(f.read_bytes()[:len(f.read_bytes()) // 3])
    names = ['eight.mcap', 'empty.mcap', 'nometa', 'garbage', 'truncated', 'missing']
    return [d / n for n in names]


def _run(argv, cwd=ROOT, domain=67):
    env = ros_env(domain)
    return subprocess.run(argv, cwd=str(cwd), env=env, capture_output=True, text=True,
                          timeout=120)


def _one_line_each(stderr: str, inputs) -> None:
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert 'Traceback' not in stderr, stderr
    assert len(lines) == len(inputs), stderr
    for line, p in zip(lines, inputs):
        assert str(p) in line, (line, p)


def test_io_cli_one_line_per_bad_bag(bad_inputs):
    r = _run([PY, '-m', 'handtrack_ros.io'] + [str(p) for p in bad_inputs])
    assert r.returncode != 0
    _one_line_each(r.stderr, bad_inputs)
    assert 'no such file' in r.stderr.splitlines()[-1]


def test_evaluate_one_line_per_bad_bag(bad_inputs):
    r = _run([PY, '-m', 'handtrack_ros.tools.evaluate', '--no-progress']
             + [str(p) for p in bad_inputs])
    assert r.returncode == 1
    _one_line_each(r.stderr, bad_inputs)
    for line, p in zip(r.stderr.splitlines(), bad_inputs):
        assert line.count(str(p)) == 1, line


@pytest.mark.parametrize('which', range(6))
def test_bag_play_one_line_per_bad_bag(bad_inputs, which):
    p = bad_inputs[which]
    r = _run([PY, '-m', 'handtrack_ros.nodes.bag_play', str(p), '--exit'])
    assert r.returncode == 1
    _one_line_each(r.stderr, [p])
    assert r.stderr.startswith('bag_play: ')


def test_bag_record_one_line_for_bad_outputs(tmp_path):
    exists = write_session(make_session(n=20, truth=False), tmp_path / 'exists')
    blocker = tmp_path / 'file'
    blocker.write_text('x')
    for out, what in ((exists, 'exists'), (blocker / 'sub', 'cannot create')):
        r = _run([PY, '-m', 'handtrack_ros.nodes.bag_record', str(out)])
        assert r.returncode == 1
        _one_line_each(r.stderr, [out])
        assert what in r.stderr
    assert sorted(p.name for p in exists.iterdir()) == ['exists.mcap', 'metadata.yaml']


def test_simulate_one_line_for_bad_outputs(tmp_path, monkeypatch, capsys):
    from handtrack_ros.tools import simulate
    blocker = tmp_path / 'file'
    blocker.write_text('x')
    r = _run([PY, '-m', 'handtrack_ros.tools.simulate', '--out', str(blocker)])
    assert r.returncode != 0
    _one_line_each(r.stderr, [blocker])
    # a session folder that exists already and is not a bag: refused in one line
    s = make_session(n=20, truth=False)
    s.meta['name'] = 'taken'
    (tmp_path / 'out' / 'taken').mkdir(parents=True)
    (tmp_path / 'out' / 'taken' / 'notes.txt').write_text('mine')
    monkeypatch.setattr(simulate, 'simulate_suite', lambda *a, **k: [s])
    assert simulate.main(['--out', str(tmp_path / 'out'), '--suite', 'lab']) == 1
    err = capsys.readouterr().err
    _one_line_each(err, [tmp_path / 'out' / 'taken'])
    assert (tmp_path / 'out' / 'taken' / 'notes.txt').read_text() == 'mine'


# ---------------------------------------------------------------------- bag-named types
def test_bag_play_never_imports_a_type_named_by_the_bag(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import get_typestore, Stores
    work = tmp_path / 'work'
    marker = tmp_path / 'IMPORTED'
    for mod in ('evilpkg', 'sensor_msgz'):
        pkg = work / mod
        pkg.mkdir(parents=True)
        code = f'open({str(marker)!r}, "a").write({mod!r})\n'
        (pkg / '__init__.py').write_text(code)
        (pkg / 'msg.py').write_text(code + 'class Boom: pass\nclass Imu: pass\n')
    from rosbags.typesys import get_types_from_msg
    ts = get_typestore(Stores.ROS2_JAZZY)
    for name in ('evilpkg/msg/Boom', 'sensor_msgz/msg/Imu'):   # valid embedded definitions
        ts.register(get_types_from_msg('string data', name))
    bag = tmp_path / 'evil'
    string = ts.types['std_msgs/msg/String']
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        good = w.add_connection('/chatter', 'std_msgs/msg/String', typestore=ts)
        evil = w.add_connection('/boom', 'evilpkg/msg/Boom', typestore=ts)
        evil2 = w.add_connection('/imu', 'sensor_msgz/msg/Imu', typestore=ts)
        for k in range(5):
            raw = ts.serialize_cdr(string(data=f'hello {k}'), 'std_msgs/msg/String')
            for c in (good, evil, evil2):
                w.write(c, 1_000_000_000 + k * 10_000_000, raw)
    r = _run([PY, '-m', 'handtrack_ros.nodes.bag_play', str(bag), '--exit',
              '--start-delay', '0'], cwd=work, domain=68)
    assert not marker.exists()
    assert r.returncode == 0, r.stdout + r.stderr
    out = r.stdout + r.stderr
    skipped = [ln for ln in out.splitlines() if 'skipping' in ln]
    assert len(skipped) == 2
    assert any('/boom' in ln and 'evilpkg/msg/Boom' in ln for ln in skipped)
    assert any('/imu' in ln and 'sensor_msgz/msg/Imu' in ln for ln in skipped)
    assert 'done, 5 messages' in out


def test_message_class_allow_list():
    from handtrack_ros.nodes.bag_play import message_class
    from handtrack_ros.nodes.msgconv import ConversionError
    from sensor_msgs.msg import Imu
    assert message_class('sensor_msgs/msg/Imu') is Imu
    for name in ('os/msg/Path', 'evilpkg/msg/Boom', 'sensor_msgs/msg/../x',
                 'handtrack_ros/msg/SessionInfo', 'sensor_msgs.msg/msg/Imu'):
        with pytest.raises(ConversionError):
            message_class(name)


# ---------------------------------------------------------------------- overwrite
def test_overwrite_replaces_only_a_bag_folder(tmp_path):
    s = make_session(n=30, truth=False)
    target = tmp_path / 'folder'
    target.mkdir()
    (target / 'metadata.yaml').write_text('rosbag2_bagfile_information: {}\n')
    (target / 'thesis.tex').write_text('years of work')
    with pytest.raises(BagExistsError, match="thesis.tex"):
        write_session(s, target, overwrite=True)
    assert (target / 'thesis.tex').read_text() == 'years of work'
    (target / 'thesis.tex').unlink()
    (target / 'data').mkdir()
    with pytest.raises(BagExistsError, match="folder 'data'"):
        write_session(s, target, overwrite=True)
    (target / 'data').rmdir()
    # a bag of this package (also a killed sqlite3 recording's side files) is replaced
    for name in ('folder.db3', 'folder.db3-wal', 'folder.db3-shm', 'old_0.mcap'):
        (target / name).write_bytes(b'x')
    write_session(s, target, overwrite=True)
    assert sorted(p.name for p in target.iterdir()) == ['folder.mcap', 'metadata.yaml']
    assert len(read_session(target).imu) == 30
    # a folder without any bag file is not a bag
    other = tmp_path / 'other'
    other.mkdir()
    (other / 'x.db3-wal').write_bytes(b'x')
    with pytest.raises(BagExistsError, match='not a rosbag2 directory'):
        write_session(s, other, overwrite=True)
    assert (other / 'x.db3-wal').exists()


# ---------------------------------------------------------------------- the writer itself
@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_flushed_data_readable_while_recording_and_clean_after_close(tmp_path, storage):
    """What a crash leaves (the files copied while the writer is open) holds every message
    written before the last flush; a closed bag is an ordinary rosbag2 bag."""
    import shutil
    from rosbags.rosbag2 import Reader, StoragePlugin
    from rosbags.typesys import get_typestore, Stores
    from handtrack_ros.io.storage import BagWriter
    ts = get_typestore(Stores.ROS2_JAZZY)
    string = ts.types['std_msgs/msg/String']
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    path = tmp_path / 'live'
    w = BagWriter(path, version=9, storage_plugin=plugin, crash_safe=True)
    w.open()
    conn = w.add_connection('/chatter', 'std_msgs/msg/String', typestore=ts)
    for k in range(300):
        w.write(conn, 1_000 + k, ts.serialize_cdr(string(data=f'm{k}'), 'std_msgs/msg/String'))
        if k == 199:
            w.flush()
    crashed = tmp_path / 'crashed'
    shutil.copytree(path, crashed)                 # the files as a SIGKILL would leave them
    assert not (crashed / 'metadata.yaml').exists()
    with BagMessages(crashed) as bag:
        got = [ts.deserialize_cdr(d, 'std_msgs/msg/String').data for _, _, d in bag.messages()]
    assert got == [f'm{k}' for k in range(200)]
    w.close()
    assert sorted(p.name for p in path.iterdir()) == sorted(
        ['metadata.yaml', f'live.{"mcap" if storage == "mcap" else "db3"}'])
    with Reader(path) as r:
        assert r.message_count == 300


def test_recover_rewrites_a_damaged_bag_as_a_complete_one(tmp_path):
    from rosbags.rosbag2 import Reader
    from handtrack_ros.io.__main__ import main
    session = make_session(n=400)
    path = write_session(session, tmp_path / 'src')
    mcap = path / 'src.mcap'
    data = mcap.read_bytes()
    mcap.write_bytes(data[:int(len(data) * 0.7)])    # a recording cut off: no footer
    (path / 'metadata.yaml').unlink()
    out = tmp_path / 'fixed'
    assert main(['--recover', str(out), str(path)]) == 0
    assert (out / 'metadata.yaml').is_file()
    with Reader(out) as r:                            # plain rosbags opens it now
        assert r.message_count > 0
    a = read_session(path)
    b = read_session(out)
    assert same_array(a.imu.gyr, b.imu.gyr) and same_array(a.imu.t, b.imu.t)
    assert a.subject == b.subject
    assert main(['--recover', str(out), str(path)]) == 1   # never overwrites
