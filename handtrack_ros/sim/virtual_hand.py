"""Simulated sessions: the virtual hand wearing the sensor system (17 IMUs).

:func:`simulate` turns a protocol (:mod:`.protocols`) into a
:class:`handtrack_ros.core.session.Session` with raw IMU streams, ground truth, the
initial-pose window, Table 5 annotations and, for the lab, the optical reference;
:func:`simulate_suite` produces the paper's evaluation sets.

Sensor orientation of segment j (ENU): ``G_q_S = G_q_WCS ⊗ WCS_q_j ⊗ j_q_S`` with a random
5-10 deg mounting misalignment ``j_q_S``; the sensor sits at ``model.imu_offset[j]`` in the
segment frame. The model of the tracker assumes ``j_q_S = 1``; the truth is the segment's.
"""
from __future__ import annotations

import numpy as np

from ..core.constraints import euler_zxy
from ..core.kinematics import Kinematics
from ..core.m3 import unobservable_pose_part
from ..core.model import DOF_NAMES, JOINTS, SEGMENTS, HandModel, load_subject
from ..core.quaternion import (dq_translation_part, qconj, qmul, qrotate)
from ..core.session import GroundTruth, ImuStreams, OpticalReference, Session
from .field import FieldModel, clinic_field, lab_field
from .hand import VirtualHand
from .motion import Motion
from .protocols import (CLINIC_PROTOCOLS, LAB_PROTOCOLS, LONG_PROTOCOL, PROTOCOLS,
                        build_motion, wrist_calibration_motion)
from .sensors import (SensorParams, gyro_from_quats, mag_rows, random_misalignment,
                      specific_force)

__all__ = ['simulate', 'simulate_suite', 'list_protocols', 'SimulationError', 'SUITES',
           'initial_pose_deviation', 'POSE_SD_DEG', 'rest_tilt',
           'truth_at', 'sensor_poses', 'twin_truth']

NSEG = len(SEGMENTS)
SETTINGS = ('lab', 'clinic')
SUITES = ('lab', 'clinic', 'long')
MAX_RATE_HZ = 2000.0


class SimulationError(ValueError):
    """Bad arguments to the simulator (unknown protocol/setting, rates, model side)."""


def list_protocols(kind: str | None = None) -> tuple[str, ...]:
    """Protocol names; ``kind`` 'lab' (Table 4 + wrist calibration), 'clinic' (Table 5),
    'long', or None for all."""
    if kind is None:
        return PROTOCOLS
    table = {'lab': LAB_PROTOCOLS, 'clinic': CLINIC_PROTOCOLS, 'long': (LONG_PROTOCOL,)}
    if kind not in table:
        raise SimulationError(f'unknown kind {kind!r} (known: lab, clinic, long)')
    return table[kind]


# ====================================================================== kinematic truth

def truth_at(motion: Motion, hand: VirtualHand, t: np.ndarray) -> dict[str, np.ndarray]:
    """Kinematic truth at times t: joint angles, WCS segment poses (dual quaternions),
    the WCS pose in ENU."""
    angles = motion.angles(t)
    poses = hand.poses(angles)
    wq, wp = motion.wcs_pose(t)
    return {'angles': angles, 'poses': poses, 'wcs_quat': wq, 'wcs_pos': wp}


def sensor_poses(kin: Kinematics, poses: np.ndarray, wcs_quat: np.ndarray,
                 wcs_pos: np.ndarray, mis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sensor orientations (n, 17, 4) and positions (n, 17, 3) in ENU."""
    q = qmul(qmul(wcs_quat[:, None, :], poses[..., :4]), mis)
    p = wcs_pos[:, None, :] + qrotate(wcs_quat[:, None, :], kin.imu_positions(poses))
    return q, p


def _imu_positions_enu(motion: Motion, hand: VirtualHand, t: np.ndarray,
                       twin: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    if twin is None:
        poses = hand.poses(motion.angles(t))
        wq, wp = motion.wcs_pose(t)
    else:
        tr = twin_truth(truth_at(motion, hand, t), hand, twin)
        poses, wq, wp = tr['poses'], tr['wcs_quat'], tr['wcs_pos']
    return wp[:, None, :] + qrotate(wq[:, None, :], hand.kin.imu_positions(poses))


def twin_truth(tr: dict[str, np.ndarray], hand: VirtualHand,
               rot: tuple[np.ndarray, np.ndarray]) -> dict[str, np.ndarray]:
    """The truth ``tr`` (of :func:`truth_at`) of the twin pose: relative orientations
    ``left* ⊗ rel ⊗ right*`` per joint (``rot`` = (left, right), each (16, 4), see
    ``core.m3.unobservable_pose_part``), the forearm (WCS) turned by the wrist's left
    part so that the hand keeps its orientation in the world; joint angles from the new
    relative orientations (Eqs. (20)-(22))."""
    left, right = rot
    rel = hand.relative(tr['angles'])
    alt = qmul(qmul(qconj(left), rel), qconj(right))
    e = euler_zxy(alt).reshape(alt.shape[:-2] + (-1,))
    angles = e[..., [3 * j + 'zxy'.index(a) for j, jt in enumerate(JOINTS) for a in jt.axes]]
    return {'angles': angles, 'poses': hand.kin.forward(alt),
            'wcs_quat': qmul(tr['wcs_quat'], left[0]), 'wcs_pos': tr['wcs_pos']}


# ====================================================================== optical reference

def _optical(motion: Motion, hand: VirtualHand, rng: np.random.Generator, duration: float,
             gaps: bool) -> tuple[OpticalReference, dict]:
    """Vicon-like reference of Setting 1 (Section 3.1): F1-F3 tip markers in the optical
    frame at 100 Hz on the optical clock, fixture markers, wrist-calibration trajectory."""
    yaw = rng.uniform(-np.pi, np.pi)
    q_opt_enu = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])    # z up in both
    origin = np.array([rng.uniform(0.5, 1.5), rng.uniform(0.5, 1.5), 0.0])   # ENU
    rate = 100.0
    lead = rng.uniform(0.2, 2.0)          # the optical system starts this much earlier
    phase = rng.uniform(0.0, 1.0 / rate)
    t_opt = np.arange(0.0, duration + lead - phase, 1.0 / rate) + phase
    t_sess = t_opt - lead                 # session time = optical time - lead
    noise = 0.6e-3                        # per axis -> ~1 mm 3D RMS

    def to_opt(p_enu):
        return qrotate(q_opt_enu, p_enu - origin)

    tr = truth_at(motion, hand, t_sess)
    tips_wcs = Kinematics.fingertips(tr['poses'])[:, :3]
    tips_enu = tr['wcs_pos'][:, None] + qrotate(tr['wcs_quat'][:, None], tips_wcs)
    markers = to_opt(tips_enu) + rng.normal(0.0, noise, tips_enu.shape)
    if gaps:   # a few short occlusions per marker
        for f in range(3):
            for _ in range(int(rng.integers(0, 3))):
                a = int(rng.integers(int(8 * rate), max(int(8 * rate) + 1, len(t_opt) - 50)))
                markers[a:a + int(rng.integers(5, 30)), f] = np.nan
    # fixture: three markers on the wooden base (WCS coordinates, convention of
    # OpticalReference.fixture_frame), averaged over 100 frames
    wq0 = tr['wcs_quat'][0]
    wp0 = tr['wcs_pos'][0]
    s = hand.model.sign
    fix_wcs = np.array([[-0.02, 0.0, s * 0.09], [0.08, 0.0, s * 0.09],
                        [0.0, 0.15, s * 0.09]])
    fixture = to_opt(wp0 + qrotate(wq0, fix_wcs)) + rng.normal(0, noise / 10, (3, 3))
    # wrist calibration recording (its own motion, F3 tip only)
    wc = wrist_calibration_motion(hand, np.random.default_rng(rng.integers(2 ** 32)),
                                  np.concatenate([wp0, [0, 0, 0]]))
    tw = np.arange(0.0, wc.duration, 1.0 / rate)
    trw = truth_at(wc, hand, tw)
    f3 = Kinematics.fingertips(trw['poses'])[:, 2]
    f3_enu = wp0 + qrotate(wq0, f3)
    wrist_cal = to_opt(f3_enu) + rng.normal(0.0, noise, f3_enu.shape)
    opt_q_wcs = qmul(q_opt_enu, wq0)
    info = {'opt_q_wcs': opt_q_wcs.tolist(), 'opt_c': to_opt(wp0).tolist(),
            'clock_offset_s': float(-lead),
            'clock': 'session_time = optical_time + clock_offset_s',
            'marker_noise_m_per_axis': noise, 'rate_hz': rate,
            'marker': 'fingertip point p of F1-F3 (origin of the distal frames)'}
    return OpticalReference(t_opt, markers, fixture, wrist_cal), info


# ====================================================================== simulate

def _resolve_model(model: HandModel | None, side: str | None) -> HandModel:
    if side is not None and side not in ('left', 'right'):
        raise SimulationError(f'side must be "left" or "right", got {side!r}')
    if model is None:
        return load_subject(side=side or 'left')
    if not isinstance(model, HandModel):
        raise SimulationError(f'model must be a HandModel, got {type(model).__name__}')
    if side is not None and side != model.side:
        raise SimulationError(f'side {side!r} contradicts the model side {model.side!r}')
    return model


# default: the nominal initial pose exactly (as the paper's methods assume); 1.5 is a
# realistic "flat on the table" figure (see initial_pose_deviation and docs/methods.md, "M3")
POSE_SD_DEG = 0.0


def initial_pose_deviation(rng: np.random.Generator, sd_deg: float) -> np.ndarray:
    """Joint angles (23,) rad by which a subject's held initial pose differs from the
    nominal one (fingers straight and together flat on the table, thumb at its known CMC
    angles, wrist neutral): N(0, sd) per finger DoF (the table keeps the fingers straight),
    2 sd for the three thumb CMC angles (a prescribed thumb angle is hard to hold), 4/3 sd
    for the wrist, clipped at 2.5 sd. A method that takes the initial pose as exact
    carries these errors."""
    sd = np.full(len(DOF_NAMES), float(sd_deg))
    sd[[DOF_NAMES.index(n) for n in ('f1_cmc_flexion', 'f1_cmc_abduction',
                                     'f1_cmc_rotation')]] *= 2.0
    sd[[DOF_NAMES.index(n) for n in ('wrist_flexion', 'wrist_deviation')]] *= 4.0 / 3.0
    dev = np.clip(rng.standard_normal(len(DOF_NAMES)), -2.5, 2.5) * sd
    return np.radians(dev)


def rest_tilt(rng: np.random.Generator, tilt_deg: float | tuple[float, float]
              ) -> tuple[float, float]:
    """(pitch, roll) rad of a hand resting ``tilt_deg`` from flat (a (low, high) pair:
    uniform in it) in a uniformly random direction; (0, 0) for 0."""
    lo, hi = (tilt_deg, tilt_deg) if np.isscalar(tilt_deg) else tilt_deg
    lo, hi = float(lo), float(hi)
    if not (np.isfinite(lo) and np.isfinite(hi) and 0.0 <= lo <= hi <= 45.0):
        raise SimulationError(f'rest_tilt_deg must be within [0, 45] degrees, got {tilt_deg!r}')
    if hi == 0.0:
        return (0.0, 0.0)
    mag = np.radians(rng.uniform(lo, hi))
    phi = rng.uniform(0.0, 2.0 * np.pi)
    return (float(mag * np.cos(phi)), float(mag * np.sin(phi)))


def simulate(protocol: str, setting: str | None = None, seed: int = 0,
             model: HandModel | None = None, rate: float = 100.0,
             duration: float | None = None, side: str | None = None,
             sensors: SensorParams | None = None, field: FieldModel | None = None,
             trial: int = 1, optical: bool | None = None,
             optical_gaps: bool = True, pose_sd_deg: float | None = None,
             rest_tilt_deg: float | tuple[float, float] = 0.0, twin: bool = False) -> Session:
    """Simulate one recording of ``protocol`` and return it as a Session.

    protocol: one of :func:`list_protocols`; setting: 'lab' (homogeneous field; forearm
    in the fixture for Table 4) or 'clinic' (disturbed field around a table), default
    'lab' for Table 4 protocols and 'clinic' otherwise; seed: every random choice (motion
    variation, sensor errors, field remanence, optical clock) -> bit-identical arrays for
    the same arguments; rate: gyro/acc rate in Hz (magnetometer at most 100 Hz);
    duration: length of the LONG session in s (default 1200); sensors: error model
    (default MPU-9250-like; ``SensorParams.clean()`` for ideal sensors); field: override
    the field model; optical: attach the optical reference (default: lab Table 4);
    pose_sd_deg: how exactly the subject holds the initial pose (default
    ``POSE_SD_DEG``; see :func:`initial_pose_deviation`; 0: exactly the nominal pose);
    rest_tilt_deg: the hand (with the forearm) rests this far from flat, the whole session
    (initial pose included), in a random direction of pitch and roll; a (low, high) pair
    draws the angle uniformly in it (see :func:`rest_tilt`; 0: flat); twin: the session
    whose truth is the same motion without the unobservable part of the initial-pose
    deviation (``core.m3.unobservable_pose_part``: hinge flexions, the thumb CMC's twist,
    the wrist's flexion) and whose IMUs' mountings take up the difference (every random
    draw the same): its IMU orientations, rates, gravity and magnetic field (in the lab's
    homogeneous field) are the original's to rounding, its accelerations differ by the
    lever-arm part only; the truth differs (``meta['initial_pose_deviation_deg']`` is the
    twin's); no optical reference.
    """
    if protocol not in PROTOCOLS:
        raise SimulationError(f'unknown protocol {protocol!r} (known: {", ".join(PROTOCOLS)})')
    if setting is None:
        setting = 'lab' if protocol in LAB_PROTOCOLS else 'clinic'
    if setting not in SETTINGS:
        raise SimulationError(f'setting must be "lab" or "clinic", got {setting!r}')
    try:
        rate = float(rate)
    except (TypeError, ValueError):
        raise SimulationError(f'rate must be a number of Hz, got {rate!r}') from None
    if not (np.isfinite(rate) and 10.0 <= rate <= MAX_RATE_HZ):
        raise SimulationError(f'rate must be in [10, {MAX_RATE_HZ:.0f}] Hz, got {rate!r}')
    if duration is not None and protocol != LONG_PROTOCOL:
        raise SimulationError('duration applies to the LONG protocol only')
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise SimulationError(f'seed must be a non-negative integer, got {seed!r}')
    model = _resolve_model(model, side)
    sensors = SensorParams() if sensors is None else sensors
    if not isinstance(sensors, SensorParams):
        raise SimulationError('sensors must be a SensorParams')
    proto_index = PROTOCOLS.index(protocol)
    ss = np.random.SeedSequence([int(seed), proto_index, int(trial), 0 if setting == 'lab' else 1])
    r_motion, r_sensor, r_field, r_opt = [np.random.default_rng(s) for s in ss.spawn(4)]

    pose_sd_deg = POSE_SD_DEG if pose_sd_deg is None else float(pose_sd_deg)
    if not (np.isfinite(pose_sd_deg) and 0.0 <= pose_sd_deg <= 20.0):
        raise SimulationError(f'pose_sd_deg must be in [0, 20] degrees, got {pose_sd_deg!r}')
    (r_pose,) = [np.random.default_rng(s) for s in ss.spawn(1)]   # 5th stream: others same
    deviation = initial_pose_deviation(r_pose, pose_sd_deg)
    hand = VirtualHand(model, deviation)
    kin = hand.kin
    motion = build_motion(protocol, hand, r_motion, setting, duration, trial)
    (r_tilt,) = [np.random.default_rng(s) for s in ss.spawn(1)]   # 6th stream: others same
    motion.tilt = rest_tilt(r_tilt, rest_tilt_deg)
    if field is None:
        field = lab_field() if setting == 'lab' else clinic_field(r_field)

    ts = 1.0 / rate
    n = int(np.floor(motion.duration * rate + 1e-9)) + 1
    t = np.arange(n) * ts
    # orientation grid t_{-1} .. t_{N-1} (gyro = mean rate over each interval)
    tg = np.arange(-1, n) * ts
    tr = truth_at(motion, hand, tg)
    mis = random_misalignment(r_sensor, NSEG, sensors.misalignment_deg)
    rot = None
    if twin:
        rot = unobservable_pose_part(deviation, model.thumb_initial_pose)
        tr0 = {k: v[:1] for k, v in tr.items()}
        tr = twin_truth(tr, hand, rot)
        # the mountings that make the twin's IMU orientations the original's
        seg = qmul(tr0['wcs_quat'][0], tr0['poses'][0, :, :4])
        seg_twin = qmul(tr['wcs_quat'][0], tr['poses'][0, :, :4])
        mis = qmul(qmul(qconj(seg_twin), seg), mis)
        deviation = tr['angles'][1] - hand.initial_angles()
    q_s, p_s = sensor_poses(kin, tr['poses'], tr['wcs_quat'], tr['wcs_pos'], mis)
    gyr_true = gyro_from_quats(q_s, ts)
    q_s, p_s = q_s[1:], p_s[1:]
    h = min(1e-3, ts / 4.0)
    p_minus = _imu_positions_enu(motion, hand, t - h, rot)
    p_plus = _imu_positions_enu(motion, hand, t + h, rot)
    acc_true = specific_force(q_s, p_minus, p_s, p_plus, h)
    rows = mag_rows(n, rate, sensors.mag_rate)
    mag_true = np.full((n, NSEG, 3), np.nan)
    mag_true[rows] = qrotate(qconj(q_s[rows]), field(p_s[rows]))

    # sensor errors (drawn in a fixed order from the sensor stream)
    b_gyr = r_sensor.uniform(-1, 1, (NSEG, 3)) * sensors.gyr_bias_max
    b_acc = r_sensor.uniform(-1, 1, (NSEG, 3)) * sensors.acc_bias_max
    b_mag = r_sensor.uniform(-1, 1, (NSEG, 3)) * sensors.mag_bias_max
    rw = r_sensor.normal(0.0, sensors.gyr_bias_rw * np.sqrt(ts), (n, NSEG, 3))
    rw = np.cumsum(rw, axis=0)
    sg = sensors.gyr_noise_density * np.sqrt(rate / 2.0)
    sa = sensors.acc_noise_density * np.sqrt(rate / 2.0)
    gyr = gyr_true + b_gyr + rw + r_sensor.normal(0.0, 1.0, (n, NSEG, 3)) * sg
    acc = acc_true + b_acc + r_sensor.normal(0.0, 1.0, (n, NSEG, 3)) * sa
    mag = mag_true + b_mag + r_sensor.normal(0.0, 1.0, (n, NSEG, 3)) * sensors.mag_noise
    # thermal warm-up of the gyro zero-rate output (drawn last: other errors unchanged)
    k_temp = r_sensor.uniform(-1, 1, (NSEG, 3)) * sensors.gyr_temp_coeff
    warm = sensors.warmup_delta_t * (1.0 - np.exp(-t / sensors.warmup_tau))
    gyr = gyr + warm[:, None, None] * k_temp
    imu = ImuStreams(t, gyr, acc, mag, np.ones((n, NSEG), dtype=bool))

    poses = tr['poses'][1:]
    truth = GroundTruth(
        seg_quat=poses[..., :4].copy(), seg_pos=dq_translation_part(poses),
        fingertips=Kinematics.fingertips(poses), contacts=kin.contacts(poses),
        joint_angles=tr['angles'][1:], wcs_quat=tr['wcs_quat'][1:], wcs_pos=tr['wcs_pos'][1:])

    name = protocol if trial == 1 else f'{protocol}-{trial}'
    meta = {
        'name': f'sim_{setting}_{name}_s{seed}', 'setting': setting, 'experiment': protocol,
        'trial': int(trial), 'seed': int(seed), 'description': motion.description,
        'simulated': True, 'rate_hz': rate, 'mag_rate_hz': min(sensors.mag_rate, rate),
        'sensors': sensors.to_dict(), 'field': field.describe(),
        'imu_misalignment_wxyz': mis.tolist(), 'gyr_bias_rad_s': b_gyr.tolist(),
        'acc_bias_m_s2': b_acc.tolist(), 'mag_bias_T': b_mag.tolist(),
        'gyr_bias_final_rad_s': (b_gyr + rw[-1] + warm[-1] * k_temp).tolist(),
        'sync_event_s': motion.sync_event, 'unobservable_twin': bool(twin),
        'rest_tilt_deg': [round(float(np.degrees(v)), 3) for v in motion.tilt],
        'initial_pose_deviation_deg': dict(zip(DOF_NAMES, np.degrees(deviation).round(3)
                                               .tolist())),
    }
    meta.update(motion.extra)
    opt = None
    if optical is None:
        optical = setting == 'lab' and protocol in LAB_PROTOCOLS and not twin
    if optical and twin:
        raise SimulationError('a twin session has no optical reference (optical=False)')
    if optical:
        opt, info = _optical(motion, hand, r_opt, motion.duration, optical_gaps)
        meta['optical'] = info
    return Session(imu=imu, subject=model.to_dict(), truth=truth,
                   initial_pose=tuple(float(v) for v in motion.initial_pose),
                   annotations=list(motion.annotations), meta=meta, optical=opt)


def simulate_suite(kind: str, seeds=(0,), model: HandModel | None = None,
                   rate: float = 100.0, side: str | None = None,
                   long_minutes: float = 20.0, sensors: SensorParams | None = None,
                   protocols=None, pose_sd_deg: float | None = None,
                   rest_tilt_deg: float | tuple[float, float] = 0.0) -> list[Session]:
    """The evaluation sets: 'lab' = Table 4 (+ wrist calibration) in the homogeneous field,
    'clinic' = Table 5 with P1-P3 twice (two trials) and P4 once (Section 3.2.2), 'long' =
    one long mixed session per seed (``long_minutes``)."""
    if kind not in SUITES:
        raise SimulationError(f'unknown suite {kind!r} (known: {", ".join(SUITES)})')
    if isinstance(seeds, (int, np.integer)):
        seeds = (int(seeds),)
    out = []
    for seed in seeds:
        if kind == 'lab':
            for p in protocols or LAB_PROTOCOLS:
                out.append(simulate(p, 'lab', seed, model, rate, side=side, sensors=sensors,
                                    pose_sd_deg=pose_sd_deg, rest_tilt_deg=rest_tilt_deg))
        elif kind == 'clinic':
            for p in protocols or CLINIC_PROTOCOLS:
                for trial in ((1, 2) if p != 'P4' else (1,)):
                    out.append(simulate(p, 'clinic', seed, model, rate, side=side,
                                        sensors=sensors, trial=trial,
                                        pose_sd_deg=pose_sd_deg,
                                        rest_tilt_deg=rest_tilt_deg))
        else:
            out.append(simulate(LONG_PROTOCOL, 'clinic', seed, model, rate,
                                duration=60.0 * long_minutes, side=side, sensors=sensors,
                                pose_sd_deg=pose_sd_deg, rest_tilt_deg=rest_tilt_deg))
    return out
