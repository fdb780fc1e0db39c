"""The one place that converts units at the edge.  Inside everything is SI."""
import math

RPM_TO_RAD_S = 2.0 * math.pi / 60.0
RAD_S_TO_RPM = 60.0 / (2.0 * math.pi)
DEG_TO_RAD = math.pi / 180.0
