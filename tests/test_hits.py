"""The HitMonitor's episode ring: a long bout's late strikes are recorded and judged."""

import numpy as np
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder

from shunjun_drake import scene
from shunjun_drake.hits import (
    ContactLog,
    HitMonitor,
    add_force,
    begin_episode,
    classify_strike,
    contacts_between,
)
from shunjun_drake.robot import RobotParams
from shunjun_drake.scene.opponent import OpponentPlacement
from shunjun_drake.scene.placement import add_scene

PERIOD_S = 0.004
STRIKE_EVERY_S = 2.0
STRIKES = 40            # an 80 s bout: five times the ring of 8 episodes per pair


def _monitor():
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.001)
    add_scene(plant, robot=RobotParams(), opponent=OpponentPlacement())
    plant.Finalize()
    monitor = HitMonitor(scene_graph, plant, period_s=PERIOD_S)
    (row,) = [r for (a, b), r in monitor._row.items()
              if monitor._names[a][1] == scene.SHINAI_VALID
              and monitor._names[b] == (scene.OPPONENT_MODEL_NAME, "men")]
    return monitor, row


def _strike(monitor, context, row, t0):
    """The shinai's valid part on the men for 5 samples from t0 (as _update records it)."""
    table = np.array(context.get_discrete_state(monitor._table).value()).reshape(
        -1, monitor._cols)
    for i in range(5):
        now = t0 + i * PERIOD_S
        if begin_episode(table, row, now, monitor._rejoin_s):
            k = int(np.nanargmax(table[row, 0:-1:9])) * 9
            table[row, k + 1:k + 9] = [-0.001, 0.4, 0.0, 1.2, 0.1, 0.0, 0.0, 1.5]
        add_force(table, row, now, 25.0, PERIOD_S)
    context.get_mutable_discrete_state(monitor._table).SetFromVector(table.ravel())


def test_long_bout_late_strikes_are_recorded_and_judged():
    monitor, row = _monitor()
    context = monitor.CreateDefaultContext()
    port = monitor.GetOutputPort("contacts")
    contact_log = ContactLog()
    starts = [1.0 + k * STRIKE_EVERY_S for k in range(STRIKES)]
    for t0 in starts:
        contact_log.add(port.Eval(context))      # play_bout reads at each strike's start
        _strike(monitor, context, row, t0 + 0.5)
        context.SetTime(t0 + 0.6)
    # One read at the end holds the newest 8 episodes: the last strikes (the old
    # table kept the first 8, and every strike after ~16 s read as a miss).
    last = port.Eval(context)
    assert len(last) == 8
    assert [c.time_s for c in last] == [t + 0.5 for t in starts[-8:]]
    final = classify_strike(contacts_between(last, starts[-1], np.inf), "men")
    assert final.result == "valid_hit", final.message
    assert final.peak_force_n == 25.0
    # Read at every strike's start, every strike of the bout is judged.
    contact_log.add(last)
    contacts = contact_log.contacts()
    assert len(contacts) == STRIKES
    ends = starts[1:] + [np.inf]
    verdicts = [classify_strike(contacts_between(contacts, a, b), "men").result
                for a, b in zip(starts, ends)]
    assert verdicts == ["valid_hit"] * STRIKES
    impulse = [c.impulse_n_s for c in contacts]
    np.testing.assert_allclose(impulse, 5 * 25.0 * PERIOD_S)


def test_touch_within_rejoin_is_one_episode():
    table = np.full((1, 8 * 9 + 1), np.nan)
    table[:, -1] = -np.inf
    assert begin_episode(table, 0, 1.0, 0.05)
    assert not begin_episode(table, 0, 1.04, 0.05)      # the shinai bounced: same strike
    assert begin_episode(table, 0, 1.2, 0.05)
    assert np.count_nonzero(~np.isnan(table[0, 0:-1:9])) == 2
