"""handtrack-demo: the live chain on a simulated session, with fingertip errors per method.

No hardware needed. A simulated clinic session (``handtrack_ros.sim``, protocol P3 pinch by
default; ``--synthetic`` uses the small built-in session of
:mod:`handtrack_ros.tools.synthetic` instead) is played by the virtual device through a
pseudo-terminal into the live chain, each node its own process on a private ROS domain
(localhost discovery): imu_driver -> segment_fusion -> hand_solver. This process stands in
for the FES controller: it records the fingertips (and the raw IMU topics). At the end it
prints the fingertip errors against the simulated truth:

* the method the solver ran live (``--method``, default M2) from the fingertips received;
* B, M1 and M2 from the offline batch pipeline (``core.pipeline.run_batch``) on the raw IMU
  topics as recorded from the live driver (so quantised through the frame format exactly
  as the live chain saw them), which also shows how close live and offline agree.

``--view`` adds the clinician's view: ``hand_viewer`` runs with the chain (open
http://localhost:8080, ``--view-port``) and shows the hand live; after the table the same
page replays the session with the simulated truth beside the estimate until Ctrl-C
(:mod:`handtrack_ros.tools.view`). Without it the demo is not interactive.
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path
import sys
import tempfile
import time

import numpy as np

from ..core.model import FINGERS, load_subject, subject_from_dict
from ..core.pipeline import METHODS, run_batch
from .live_chain import (ChainRecorder, LiveChain, first_frame, frame_index, load_send_log,
                         save_session_npz)

__all__ = ['main']

TAIL = 0.5


def _session(opt):
    if opt.synthetic:
        from .synthetic import synthetic_session
        return synthetic_session(20.0, 100.0, rest=4.0, seed=opt.seed, mag_every=2), \
            'synthetic (handtrack_ros.tools.synthetic)'
    from ..sim import simulate
    s = simulate(opt.protocol, setting='clinic', seed=opt.seed)
    return s, f'simulated clinic session {opt.protocol}, seed {opt.seed} (handtrack_ros.sim)'


def _errors(tips: np.ndarray, valid: np.ndarray, truth: np.ndarray) -> dict:
    e = np.linalg.norm(tips - truth, axis=-1) * 1e3
    e = np.where(valid, e, np.nan)
    out = {'valid': float(valid.mean()), 'mean': float(np.nanmean(e)),
           'median': float(np.nanmedian(e)), 'p95': float(np.nanpercentile(e, 95))}
    out['per_finger'] = [float(np.sqrt(np.nanmean(e[:, i] ** 2))) for i in range(5)]
    return out


def _row(name: str, source: str, r: dict) -> str:
    pf = ' '.join(f'{v:6.1f}' for v in r['per_finger'])
    return (f'{name:6s} {source:34s} {r["valid"] * 100:5.1f}% {r["mean"]:7.1f} '
            f'{r["median"]:7.1f} {r["p95"]:7.1f}   {pf}')


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='handtrack-demo', description=__doc__.split('\n')[0])
    ap.add_argument('--protocol', default='P3', help='simulated protocol (default P3)')
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--synthetic', action='store_true',
                    help='use the small synthetic session instead of the simulator')
    ap.add_argument('--method', default='M2', choices=tuple(METHODS),
                    help='method the live solver runs (default M2)')
    ap.add_argument('--domain', type=int, default=int(os.environ.get('HANDTRACK_DEMO_DOMAIN',
                                                                     '39')))
    ap.add_argument('--workdir', default=None, help='keep logs here')
    ap.add_argument('--view', action='store_true',
                    help='show the hand in a web page (live, then the replay until Ctrl-C)')
    ap.add_argument('--view-port', type=int, default=8080, help='port of that page')
    opt = ap.parse_args(argv)
    work = Path(opt.workdir) if opt.workdir else Path(tempfile.mkdtemp(prefix='handtrack_demo_'))
    work.mkdir(parents=True, exist_ok=True)
    session, what = _session(opt)
    model = subject_from_dict(session.subject) if session.subject else load_subject()
    subject_file = work / 'subject.yaml'
    import yaml
    subject_file.write_text(yaml.safe_dump({'subject': model.to_dict()}), encoding='utf-8')
    imu = session.imu
    rate = float(round(imu.rate, 6))
    mag_rate = float(round(imu.mag_rate, 6))
    n = len(imu)
    print(f'handtrack-demo: {what}: {n} samples at {rate:g} Hz '
          f'({n / rate:.1f} s), 17 IMUs; ROS_DOMAIN_ID {opt.domain}, logs in {work}')
    npz = save_session_npz(imu, work / 'session.npz')
    link = work / 'ttyHAND'
    send_log = work / 'send.csv'
    rec = None
    t_start = time.monotonic()
    with LiveChain(opt.domain, work / 'logs') as chain:
        try:
            rec = ChainRecorder(opt.domain, raw=True)
            chain.start_node('imu_driver', 'handtrack_ros.nodes.driver_node',
                             {'port': str(link), 'reconnect_interval': 0.05})
            chain.start_node('segment_fusion', 'handtrack_ros.nodes.fusion_node',
                             {'rate': rate, 'rate_from_stamps': False, 'mag_rate': mag_rate,
                              'subject_file': str(subject_file)})
            chain.start_node('hand_solver', 'handtrack_ros.nodes.solver_node',
                             {'method': opt.method, 'subject_file': str(subject_file)})
            if opt.view:
                chain.start_node('hand_viewer', 'handtrack_ros.nodes.viewer',
                                 {'port': opt.view_port, 'subject_file': str(subject_file)})
                print(f'handtrack-demo: live view at http://localhost:{opt.view_port} '
                      '(hand_viewer)', flush=True)
            ok = rec.wait_graph({'forearm/imu/data_raw': (1, 2), 'f5d/imu/mag': (1, 2),
                                 'segment_orientations': (1, 1), 'fingertips': (1, 1)}, 40.0)
            if not ok:
                print('handtrack-demo: the nodes did not come up; see the logs in', work)
                return 1
            print(f'handtrack-demo: chain up after {time.monotonic() - t_start:.1f} s; '
                  'playing (hold still for the initial pose is part of the session) ...',
                  flush=True)
            chain.start_device(npz, link, send_log,
                               ['--loop', '--run-time', str(n / rate + TAIL)])
            while chain.alive('virtual_device'):
                rec.spin_for(0.25)
            rec.spin_for(1.0)
        finally:
            if rec is not None:
                rec.close()
    data = rec.data
    log = load_send_log(send_log)
    if not data.raw_order:
        print('handtrack-demo: no IMU data arrived; see', work / 'logs')
        return 1
    j0 = first_frame(data.raw_order, log['send_wall_ns'])
    stamps = np.asarray(data.raw_order[:n - j0], dtype=np.int64)
    st, _, tips, valid = data.tip_arrays()
    keep = np.isin(st, stamps)
    idx = frame_index(st[keep], stamps, rate)
    m = len(stamps)
    live_tips = np.full((m, 5, 3), np.nan)
    live_valid = np.zeros((m, 5), bool)
    live_tips[idx] = tips[keep]
    live_valid[idx] = valid[keep]
    truth = session.truth.fingertips[j0:j0 + m]
    print(f'handtrack-demo: frames sent {m} (from the first one the driver saw), '
          f'fingertip messages received {int(keep.sum())}, initial pose at '
          + (f'{(data.events[0] - stamps[0]) * 1e-9 + j0 / rate:.2f} s'
             if data.events else 'never'))
    raw = data.raw_streams(rate, stamps)
    offline = run_batch(raw, model, methods=('B', 'M1', 'M2', 'M3'))
    print('\nFingertip error against the simulated truth, mm (frames after the initial pose'
          ' where the method gives a fingertip):')
    print(f'{"method":6s} {"source":34s} {"valid":>6s} {"mean":>7s} {"median":>7s} '
          f'{"p95":>7s}   ' + ' '.join(f'{f:>6s}' for f in FINGERS) + '  (RMSE per finger)')
    print(_row(opt.method, 'live chain (fingertips topic)',
               _errors(live_tips, live_valid, truth)))
    for name, r in offline.items():
        print(_row(name, 'offline on recorded raw topics', _errors(r.fingertips, r.valid,
                                                                   truth)))
    ref = offline.get(opt.method)
    if ref is not None:
        both = live_valid & ref.valid
        if both.any():
            d = np.linalg.norm(live_tips - ref.fingertips, axis=-1)[both] * 1e3
            print(f'\nlive {opt.method} vs offline {opt.method}: max difference {d.max():.4f} mm '
                  f'over {int(both.sum())} fingertip samples')
    print(f'handtrack-demo: done in {time.monotonic() - t_start:.0f} s')
    if opt.view:
        _replay(session, model, opt.view_port)
    return 0


def _replay(session, model, port: int) -> None:
    """The demo session in the view, with its truth, until Ctrl-C."""
    import signal
    from .view import SessionPlayer
    # rclpy (the recorder of the run) took SIGINT over: Ctrl-C must end the replay again
    signal.signal(signal.SIGINT, signal.default_int_handler)
    player = SessionPlayer(session, model, port=port, title='handtrack_ros demo session')
    print(f'handtrack-demo: the session replayed with its truth at '
          f'http://localhost:{player.port} (Ctrl-C to stop)', flush=True)
    try:
        player.run()
    except KeyboardInterrupt:
        pass
    finally:
        player.close()


if __name__ == '__main__':
    sys.exit(main())
