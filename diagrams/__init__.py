"""Data package `shunjun_drake.diagrams`: the shipped scenario files (sim, sim_camera, ...).

Nothing to import; shunjun_drake.resources.scenario_path() finds a scenario by name.
"""
