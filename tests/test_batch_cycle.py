"""The executor's batch cycle (mt_executor.batch_cycle) driven by a simulator in the test:
startup, reset, lockstep, the evaluation and the stop, and the policies it takes."""
from collections import Counter
from types import SimpleNamespace

from conftest import assert_imports_without_rclpy
from mt_executor.batch_cycle import BatchCycle, Ports
from mt_executor.rollout import InitialPolicy
from mt_executor.schedule import BatchSchedule
from mt_executor.tasks import make_task
from mt_learner.policy import Policy
from mt_sim.batch import BatchSim
from mt_sim.robots import make_robot


class Log:
    def __init__(self):
        self.lines = []

    def __getattr__(self, level):
        return lambda text, **kwargs: self.lines.append((level, text))


def cycle_of(task, max_batches=1, wait_for_policy=False, sim_envs=None):
    out = SimpleNamespace(resets=[], efforts=[], transitions=[], episodes=[], stopped=[])
    ports = Ports(simulator_ready=lambda: True, learner_listens=lambda: True,
                  send_reset=lambda ids, req: out.resets.append((ids, req)),
                  publish_effort=lambda msg, u: out.efforts.append((msg.step, u)),
                  publish_records=lambda t, e: (out.transitions.extend(t),
                                                out.episodes.extend(e)),
                  stop=out.stopped.append)
    log, counts = Log(), Counter()
    cycle = BatchCycle(task, BatchSchedule(0, max_batches, wait_for_policy=wait_for_policy),
                       InitialPolicy(task), 0, seed=1, wait_for_policy=wait_for_policy,
                       policy_timeout=5.0, replay=False, rollout_dir='', log=log,
                       counts=counts, seconds=Counter(), ports=ports,
                       waiting_note='waiting for the simulator')
    return cycle, out, log, counts


def state(sim):
    n = sim.num_joints
    return SimpleNamespace(step=sim.step, num_envs=sim.num_envs, num_joints=n,
                           control_period=sim.control_period,
                           position=sim.state[:, :n].ravel(), velocity=sim.state[:, n:].ravel(),
                           effort=sim.applied.ravel(), fallen=sim.fallen.tolist())


def test_a_batch_and_the_evaluation_run_in_lockstep_and_then_the_cycle_stops():
    task = make_task('swingup1', episodes=1, balance_duration=0.5)
    sim = BatchSim(make_robot(task.robot), task.num_envs(), task.control_period)
    cycle, out, log, counts = cycle_of(task)
    cycle.on_state(state(sim))          # the simulator's first state: startup is over
    cycle.on_timer()
    for _ in range(100000):
        if out.stopped:
            break
        if cycle.phase == 'resetting' and out.resets:
            ids, req = out.resets.pop()
            B = len(ids) or sim.num_envs
            sim.reset(ids, req.position.ravel(), req.velocity.ravel(), req.push[:B])
            cycle.on_reset_result(sim.step, None)
            cycle.on_state(state(sim))  # the simulator publishes the state after the reset
            continue
        step, u = out.efforts.pop()
        sim.advance(u)
        cycle.on_state(state(sim))
    assert out.stopped == [0] and cycle.phase == 'done'
    assert [b['evaluation'] for b in cycle.batch_log] == [False, True]
    assert len(out.episodes) == task.batch_size(), 'the evaluation\'s records are not published'
    assert sum(e.num_transitions for e in out.episodes) == len(out.transitions)
    assert cycle.evaluation['policy_version'] == 0 and counts['state'] > 0
    assert ('info', 'evaluation done; stopping') in log.lines


def test_a_reset_that_is_refused_is_asked_again_and_a_malformed_state_is_ignored():
    task = make_task('swingup1', episodes=1, balance_duration=0.5)
    sim = BatchSim(make_robot(task.robot), task.num_envs(), task.control_period)
    cycle, out, log, counts = cycle_of(task)
    cycle.on_state(state(sim))
    cycle.on_timer()
    assert cycle.phase == 'resetting' and len(out.resets) == 1
    cycle.on_reset_result(None, 'busy')
    assert ('error', 'reset refused: busy; retrying in 1 s') in log.lines
    cycle._retry_at = 1e-9   # the retry is due
    cycle.on_timer()
    assert len(out.resets) == 2
    sim.reset()
    cycle.on_reset_result(sim.step, None)
    bad = state(sim)
    bad.fallen = []
    cycle.on_state(bad)
    assert counts['malformed_state'] == 1 and not out.efforts
    cycle.on_state(state(sim))
    assert len(out.efforts) == 1 and out.efforts[0][0] == sim.step


def test_policies_newer_and_valid_are_taken_the_others_refused_with_the_reason():
    task = make_task('swingup1', episodes=1)
    cycle, _, log, counts = cycle_of(task)
    meta, arrays = Policy.initial(task.template_specs()).to_arrays()
    cycle.offer_policy(2, 'swingup1', lambda: (meta, arrays))
    assert cycle.policy_version == 2 and counts['policy'] == 1
    cycle.offer_policy(1, 'swingup1', lambda: (meta, arrays))
    assert ('info', 'ignored policy version 1: version 2 is already in use') in log.lines
    cycle.offer_policy(3, 'swingup2', lambda: (meta, arrays))
    assert cycle.policy_version == 2 and counts['rejected_policy'] == 1
    assert cycle.rejected_policies == ["version 3: it is for task 'swingup2', not 'swingup1'"]


def test_the_executor_s_cores_import_without_rclpy():
    assert_imports_without_rclpy('mt_executor.batch_cycle', 'mt_executor.robot_loop', 'mt_executor.messages')
