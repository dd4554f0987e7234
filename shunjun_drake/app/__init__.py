"""Whole-robot programs: the demo match, the closed-loop bout, the real-robot run, calibration
collection, servo identification."""
