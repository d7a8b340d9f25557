"""Independent starts of a run (mt_learner.starts): which batches each update learns from,
and which start the run goes on with."""
import math

import pytest

from mt_learner.config import LearnerConfig
from mt_learner.starts import JUDGED, Starts


def accepted(predicate, batches=range(40)):
    return [b for b in batches if predicate(b)]


def test_without_starts_every_update_learns_from_everything():
    plain = Starts.of(LearnerConfig())
    assert (plain.count, plain.choosing_batches) == (1, 0)
    assert plain.learns_from(7, None) is None
    assert [plain.start_of(b) for b in (0, 9, 10)] == [None, None, None]
    assert not plain.cold(0) and not plain.ends_start(9), 'the first update is warm-capable'
    assert plain.update_index(7) == 7


def test_each_start_learns_from_its_own_batches_then_the_kept_one_goes_on():
    starts = Starts(count=3, batches=4)
    assert starts.choosing_batches == 12
    assert [starts.start_of(b) for b in (0, 3, 4, 11, 12)] == [0, 0, 1, 2, None]
    assert [b for b in range(20) if starts.cold(b)] == [0, 4, 8]
    assert [b for b in range(20) if starts.ends_start(b)] == [3, 7, 11]
    assert accepted(starts.learns_from(6, None)) == [4, 5, 6]
    assert accepted(starts.learns_from(8, None)) == [8], 'a new start forgets the others'
    assert accepted(starts.learns_from(14, chosen=1)) == [4, 5, 6, 7, 12, 13, 14]
    assert [starts.update_index(b) for b in (4, 7, 12, 14)] == [0, 3, 4, 6], \
        'the kept start counts its updates on: its schedules continue where it stopped'


def test_the_start_with_the_best_last_greedy_returns_is_kept():
    starts = Starts(count=3, batches=5)
    returns = {b: -40.0 for b in range(15)}
    returns.update({3: -10.0, 4: -12.0, 2: -50.0})       # start 0: last three -50 -10 -12
    returns.update({7: -20.0, 8: -20.0, 9: -20.0})       # start 1: -20 on average
    returns.update({12: -5.0, 13: -90.0, 14: -5.0})      # start 2: one bad update in three
    assert JUDGED == 3
    scores = starts.scores(returns)
    assert scores == pytest.approx([-24.0, -20.0, -100.0 / 3])
    assert starts.choose(returns) == 1
    del returns[8]
    assert starts.scores(returns)[1] == -math.inf, 'a missing greedy return counts as worst'
    assert starts.choose(returns) == 0
    tie = {b: -30.0 for b in range(15)}
    assert starts.choose(tie) == 0, 'ties: the earliest start'
