"""The one place that converts units at the edge.  Inside everything is SI."""
import math

RPM_TO_RAD_S = 2.0 * math.pi / 60.0
RAD_S_TO_RPM = 60.0 / (2.0 * math.pi)
DEG_TO_RAD = math.pi / 180.0


def rpm_to_rad_s(rpm):
    """Shaft speed [rpm] -> [rad/s]; works on floats and numpy arrays."""
    return rpm * RPM_TO_RAD_S


def rad_s_to_rpm(omega):
    """Shaft speed [rad/s] -> [rpm]; works on floats and numpy arrays."""
    return omega * RAD_S_TO_RPM
