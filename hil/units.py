"""Conversions between the human units of files and output (mm, deg) and SI in code (m, rad).

Each function accepts a scalar or an array-like and returns a numpy float (a `float` subclass)
or an array.
"""

import numpy as np

MM_PER_M = 1000.0


def mm_to_m(value_mm):
    """Millimetres to metres."""
    return np.divide(value_mm, MM_PER_M)


def m_to_mm(value_m):
    """Metres to millimetres."""
    return np.multiply(value_m, MM_PER_M)


def deg_to_rad(value_deg):
    """Degrees to radians."""
    return np.radians(value_deg)


def rad_to_deg(value_rad):
    """Radians to degrees."""
    return np.degrees(value_rad)


def wrap_rad(angle_rad):
    """Wrap an angle (or array of angles) to [-pi, pi)."""
    return np.mod(np.add(angle_rad, np.pi), 2 * np.pi) - np.pi
