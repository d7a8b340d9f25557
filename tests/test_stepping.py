"""The simulator node's pure cores: stepping (mt_sim.stepping), its parameters
(mt_sim.sim_parameters) and the link markers (mt_sim.markers)."""
import math
from collections import Counter

import numpy as np
import pytest

from conftest import assert_imports_without_rclpy

from mt_sim.batch import BatchSim
from mt_sim.robots import make_robot
from mt_sim.sim_parameters import SIM_PARAMETERS, sim_from_parameters
from mt_sim.stepping import Stepping


def stepping(mode='lockstep', num_envs=2, republish_period=0.0):
    counts, seconds = Counter(), Counter()
    sim = BatchSim(make_robot('pendulum2'), num_envs)
    return Stepping(sim, mode, counts, seconds, republish_period), counts


def test_lockstep_advances_on_the_current_step_and_rejects_the_rest_with_the_reason():
    s, counts = stepping()
    assert s.effort(np.zeros(4), 2, 2, 0) == '' and s.sim.step == 1
    assert counts['applied'] == 1 and s.seconds['physics'] > 0
    assert s.effort(np.zeros(4), 2, 2, 0) == ('rejected stale EffortBatch (step 0): answers '
                                              'step 0, the current state is step 1 [stale 1, '
                                              'malformed 0 so far]')
    assert s.effort(np.full(4, np.nan), 2, 2, 1).startswith('rejected malformed EffortBatch')
    assert (s.sim.step, counts['stale'], counts['malformed']) == (1, 1, 1)
    assert s.counts_text() == ('step 1: applied 1, stale 1, malformed 1, resets 0 (refused 0), '
                               'republished 0')


def test_free_running_holds_the_last_valid_command_whatever_its_step():
    s, counts = stepping('free_running', num_envs=1)
    assert s.effort([1.0, -0.5], 1, 2, 99) == '' and s.sim.step == 0
    assert s.command([np.nan, 0.0], 'c').startswith('rejected malformed command on c: ')
    assert s.held.tolist() == [[1.0, -0.5]]
    assert s.command([0.5, 0.25], 'c') == '' and s.held.tolist() == [[0.5, 0.25]]
    s.tick()
    assert s.sim.step == 1 and counts['applied'] == 2


def test_resets_are_counted_and_answered():
    s, counts = stepping()
    assert s.reset([1], [0.1, 0.2], [], [2.0]) == (True, 'reset 1 env(s), pushed; step 1')
    assert s.reset([5], [], [], []) == (False, 'env_ids must be in [0, 1], got [5]')
    assert (counts['resets'], counts['resets_refused']) == (1, 1)


def test_the_state_goes_out_again_for_a_new_subscriber_and_after_a_quiet_period():
    s, counts = stepping(republish_period=0.0)
    assert s.more_subscribers(1) and not s.more_subscribers(1) and not s.more_subscribers(0)
    assert s.more_subscribers(1)
    s.published()
    assert s.republish_due() and counts['republished'] == 1
    later, _ = stepping(republish_period=60.0)
    assert not later.republish_due()


def test_the_parameters_build_the_batch_or_say_which_one_is_wrong():
    values = {name: default for name, (default, *_rest) in SIM_PARAMETERS.items()}
    sim = sim_from_parameters({**values, 'robot': 'pendulum1', 'num_envs': 3,
                               'link_mass': [1.5]})
    assert (sim.num_envs, sim.model.link_mass) == (3, (1.5,))
    for change, message in [({'robot': 'x'}, "parameter 'robot' is 'x'"),
                            ({'mode': 'x'}, "parameter 'mode' is 'x'"),
                            ({'command_topic': 'c'}, "parameter 'command_topic' needs"),
                            ({'link_mass': [-1.0, 1.0]}, 'robot parameter refused'),
                            ({'initial_position': [1.0]}, 'parameter refused')]:
        with pytest.raises(ValueError, match=message):
            sim_from_parameters({**values, **change})


def test_the_markers_draw_the_links_from_the_base_up():
    from builtin_interfaces.msg import Time
    from mt_sim.markers import link_markers, link_points
    points = link_points([0.0, math.pi / 2], [1.0, 0.5])
    np.testing.assert_allclose([(p.x, p.z) for p in points], [(0, 0), (0, 1), (0.5, 1)],
                               atol=1e-12)
    markers = link_markers([0.0, 0.0], [1.0, 0.5], Time(sec=2)).markers
    assert [m.ns for m in markers] == ['mt_links', 'mt_joints']
    assert all(m.header.frame_id == 'world' and m.header.stamp.sec == 2 and len(m.points) == 3
               for m in markers)


def test_the_simulator_s_cores_import_without_rclpy():
    assert_imports_without_rclpy('mt_sim.stepping', 'mt_sim.sim_parameters', 'mt_sim.markers')
