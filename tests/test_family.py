"""The opponent family (scene/family.py): deterministic members spanning the documented ranges."""

import numpy as np
import pytest
from pydrake.geometry import Role
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlant, MultibodyPlantConfig
from pydrake.systems.framework import DiagramBuilder

from shunjun_drake import scene
from shunjun_drake.planning.model import target_shapes
from shunjun_drake.robot import resolve_robot
from shunjun_drake.rules import TARGET_KINDS
from shunjun_drake.scene.family import (
    DO_LENGTH_RANGE_M,
    DO_RADIUS_RANGE_M,
    GUARDS,
    KIND_SHAPES,
    KOTE_LENGTH_RANGE_M,
    KOTE_RADIUS_RANGE_M,
    MEN_RADIUS_RANGE_M,
    opponent_member,
)
from shunjun_drake.station.scenario import load_scenario

MEMBERS = range(1, 201)


def test_member_zero_is_the_shipped_opponent():
    dut = opponent_member(0)
    assert dut.parts == tuple(scene.opponent_parts())
    for k, v in scene.opponent_target_centres_O().items():
        np.testing.assert_allclose(dut.target_centres_O()[k], v)
    assert dut.target("men").radius_m == scene.MEN_RADIUS_M
    assert dut.decoys == () and dut.light_scale == 1.0


def test_members_are_deterministic_per_seed_and_differ():
    assert opponent_member(17) == opponent_member(17)
    assert opponent_member(17).sdf() == opponent_member(17).sdf()
    assert opponent_member(17) != opponent_member(18)
    with pytest.raises(ValueError, match="negative"):
        opponent_member(-1)


def test_family_spans_the_documented_ranges():
    members = [opponent_member(s) for s in MEMBERS]
    shapes = {k: {m.target(k).shape for m in members} for k in TARGET_KINDS}
    assert shapes == {k: set(v) for k, v in KIND_SHAPES.items()}
    assert {m.guard for m in members} == set(GUARDS)
    for kind, (lo, hi) in (("men", MEN_RADIUS_RANGE_M), ("kote", KOTE_RADIUS_RANGE_M),
                           ("do", DO_RADIUS_RANGE_M)):
        r = np.array([m.target(kind).radius_m for m in members])
        assert r.min() >= lo and r.max() <= hi
        # spans the range: the extremes within 15 % of its ends
        assert r.min() <= lo + 0.15 * (hi - lo) and r.max() >= hi - 0.15 * (hi - lo), kind
    for kind, (lo, hi) in (("kote", KOTE_LENGTH_RANGE_M), ("do", DO_LENGTH_RANGE_M)):
        n = np.array([m.target(kind).length_m for m in members])
        assert n.min() >= lo and n.max() <= hi
        assert n.min() <= lo + 0.15 * (hi - lo) and n.max() >= hi - 0.15 * (hi - lo), kind
    decoys = [d for m in members for d in m.decoys]
    assert {"decoy_red_box", "decoy_red_cylinder", "decoy_blue_ball",
            "decoy_yellow_ball"} <= set(decoys)
    assert sum(1 for m in members if m.decoys) >= 0.6 * len(members)
    light = [m.light_scale for m in members]
    assert min(light) < 0.8 and max(light) > 1.2


def test_member_models_keep_the_naming_contract():
    for seed in (1, 2, 3, 4, 5):
        m = opponent_member(seed)
        plant = MultibodyPlant(0.0)
        (model,) = Parser(plant).AddModelsFromString(m.sdf(), "sdf")
        assert plant.GetModelInstanceName(model) == scene.OPPONENT_MODEL_NAME
        plant.GetBodyByName("opponent_body", model)
        names = [p.name for p in m.parts]
        assert len(set(names)) == len(names)
        assert set(TARGET_KINDS) <= set(names)
        assert all(n.startswith("decoy_") for n in m.decoys)
        assert not set(names) & {"men_", "kote_"}
        # the targets' truth matches the parts' poses (a plate's centre: its cylinder's axis)
        parts = {p.name: p for p in m.parts}
        for t in m.targets:
            np.testing.assert_allclose(parts[t.kind].xyz, t.xyz_O)


def test_targets_do_not_touch_each_other_or_the_decoys():
    """Each target stands clear of the other targets and of the decoys (bounding spheres
    along the kote's and do's extents), so the camera can tell them apart."""
    for seed in MEMBERS:
        m = opponent_member(seed)
        parts = {p.name: p for p in m.parts}
        men, kote = m.target("men"), m.target("kote")
        c_men, c_kote = np.array(men.xyz_O), np.array(kote.xyz_O)
        assert np.linalg.norm(c_men - c_kote) > men.radius_m + kote.radius_m, seed
        for d in m.decoys:
            c = np.array(parts[d].xyz)
            r = max(parts[d].size) if parts[d].kind != "box" else 0.87 * parts[d].size[0]
            assert np.linalg.norm(c - c_men) > men.radius_m + r + 0.01, (seed, d)
            assert np.linalg.norm(c - c_kote) > kote.radius_m + r, (seed, d)


def test_a_scenario_names_a_member_and_the_planner_sees_its_shapes():
    sc = load_scenario(data="opponent: {distance_m: 0.52, member: 7}")
    assert sc.opponent.member == 7
    truth = opponent_member(7)
    shapes = target_shapes(7)
    for t in truth.targets:
        assert shapes[t.kind].kind == t.shape
        assert shapes[t.kind].radius_m == t.radius_m
    p_A = scene.target_centre_A("men", sc.opponent)
    X_AO = scene.X_WA.inverse() @ sc.opponent.X_WO()
    np.testing.assert_allclose(p_A, X_AO @ np.array(truth.target("men").xyz_O))


def test_add_scene_loads_the_named_member():
    builder = DiagramBuilder()
    plant, sg = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.0), builder)
    scene.add_scene(plant, robot=resolve_robot("nominal"),
                    opponent=scene.OpponentPlacement(member=9))
    plant.Finalize()
    inspector = sg.model_inspector()
    names = {inspector.GetName(g) for g in inspector.GetAllGeometryIds(Role.kProximity)}
    expected = {f"opponent::{p.name}" for p in opponent_member(9).parts}
    assert expected <= names
