"""Independent starts of a run (mt_learner.starts): which batches each update learns from,
and which start the run goes on with."""
import math

import pytest

from mt_learner.config import LearnerConfig
from mt_learner.starts import Starts


def accepted(predicate, batches=range(40)):
    return [b for b in batches if predicate(b)]


def test_without_starts_every_update_learns_from_every_batch_up_to_its_own():
    """Not from a later one: a learner resumed after its update was cut short finds the next
    batch partly on disk (--overlap), which the uninterrupted run had not yet received."""
    plain = Starts.of(LearnerConfig())
    assert (plain.count, plain.choosing_batches) == (1, 0)
    assert accepted(plain.learns_from(7, None)) == list(range(8))
    assert [plain.start_of(b) for b in (0, 9, 10)] == [None, None, None]
    assert not plain.cold(0) and not plain.ends_start(9), 'the first update is warm-capable'


def test_each_start_learns_from_its_own_batches_then_the_kept_one_goes_on():
    starts = Starts(count=3, batches=4)
    assert starts.choosing_batches == 12
    assert [starts.start_of(b) for b in (0, 3, 4, 11, 12)] == [0, 0, 1, 2, None]
    assert [b for b in range(20) if starts.cold(b)] == [0, 4, 8]
    assert [b for b in range(20) if starts.ends_start(b)] == [3, 7, 11]
    assert accepted(starts.learns_from(6, None)) == [4, 5, 6]
    assert accepted(starts.learns_from(8, None)) == [8], 'a new start forgets the others'
    assert accepted(starts.learns_from(14, chosen=1)) == [4, 5, 6, 7, 12, 13, 14]


def test_the_start_with_the_best_score_is_kept():
    assert Starts.choose([-24.0, -13.5, -20.0]) == 1
    assert Starts.choose([None, -30.0, -math.inf]) == 1, 'a start without a score is worst'
    assert Starts.choose([float('nan'), -30.0]) == 1
    assert Starts.choose([-30.0, -30.0, -31.0]) == 0, 'ties: the earliest start'
    assert Starts.choose([None, None]) == 0


def test_a_start_keeps_its_best_evaluated_policy_not_its_last(tmp_path):
    """learn_batch on a logged run of two starts of three batches: each batch's greedy
    return is recorded for the policy version that ran it; at the end of the last start
    the kept start's best evaluated policy is published, although its last was worse."""
    from mt_learner.policy import Policy
    from mt_learner.policy_folder import PolicyFolder
    from mt_learner.starts import learn_batch

    class Store:  # the two things learn_batch reads of a run before the choice
        returns = {0: -40.0, 1: -14.0, 2: -30.0, 3: -40.0, 4: -20.0, 5: -16.0}

        def batch_policy_version(self, b):
            return b

        def batch_returns(self, b):
            return self.returns[b], -50.0

    config = LearnerConfig(independent_starts=2, start_batches=3)
    specs = _specs()
    folder = PolicyFolder(tmp_path, 'test', keep_every=0)
    for version in range(1, 7):  # policy v ran the greedy episode of batch v; marked by ridge
        policy = Policy.initial(specs, config.replace(ridge=float(version)))
        folder.save(*policy.to_arrays(), version)
    for b in (1, 4):  # what learn_batch records before these updates (not needed here)
        assert folder.record_start(Starts.of(config).start_of(b), b, Store.returns[b])
    first = learn_batch(Store(), specs, config, 0, 2, None, folder)
    assert not first.has_data.any(), 'start 1 begins from the initial distributions'
    kept = learn_batch(Store(), specs, config, 0, 5, None, folder)
    assert folder.starts()['scores'] == [-14.0, -16.0] and folder.starts()['chosen'] == 0
    assert kept.ridge == 1.0, 'policy 1 scored -14, the best: it is published'
    assert folder.best('start_1')['version'] == 5 and folder.start_score(1) == -16.0


def _specs():
    from mt_executor.tasks import make_task
    return make_task('swingup1').template_specs()
