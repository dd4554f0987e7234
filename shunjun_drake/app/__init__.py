"""Whole-robot programs: the demo match, the closed-loop bout, the real-robot run and bout
(fight), hardware in the loop over the emulator process (hil), calibration collection,
servo identification, sweeps and log replay."""
