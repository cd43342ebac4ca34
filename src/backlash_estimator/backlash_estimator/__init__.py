"""Backlash estimation.

Event-based pulse prefilters, switched Kalman filter for the backlash size
and switched EKF for the powertrain state and the position in the backlash
gap (Lagerberg and Egardt, Papers IV-VI); offline replay of recorded drives
with a quality verdict.
"""
