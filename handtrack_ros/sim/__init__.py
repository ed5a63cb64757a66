"""Virtual hand: a simulator of a hand wearing the 17-IMU sensor system (no ROS imports).

Main entry points: :func:`simulate`, :func:`simulate_suite`, :func:`list_protocols`,
:func:`save_npz` / :func:`load_npz`. See docs/simulator.md.
"""
from .field import FieldModel, clinic_field, earth_field, lab_field
from .npz import load_npz, save_npz
from .sensors import SensorParams
from .virtual_hand import SimulationError, list_protocols, simulate, simulate_suite

__all__ = ['simulate', 'simulate_suite', 'list_protocols', 'SimulationError', 'SensorParams',
           'FieldModel', 'lab_field', 'clinic_field', 'earth_field', 'save_npz', 'load_npz']
