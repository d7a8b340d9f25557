"""Independent starts of a run, and the choice among them (not in the paper).

Which variant of its plan a swingup2 run settles on is decided in its first updates, by the
luck of its first batches, and kept to the end; a run's early greedy returns predict its
final one well. So with ``independent_starts`` S > 1 a run begins S times: batches 0 .. N-1
(N = ``start_batches``) learn from the initial distributions, batches N .. 2N-1 again from
nothing, and so on, each start from its own batches only. After batch S N - 1 the start
whose greedy episodes scored best is kept: the policy that scored it is published, and the
run goes on learning from that start's batches and every later one, as if the other starts
had not been. Their data stay in the run's log. S = 1 (the default) is the plain run.

A start is judged by the best of its own greedy evaluations, not by its last policy: the
greedy episode is the exact return of the policy it ran (it starts from the task's fixed
conditions, in a deterministic simulator), while a start's last update is never evaluated
and may be its worst. Every published policy keeps its version (the batch after which it was
learned, plus one); a start's first batch runs with the initial distributions
(`Policy.initial`), the others with policies it learned, its candidates. Each start's best
evaluated policy is kept in ``policy/start_K.npz`` and the choice in ``policy/starts.json``
(`mt_learner.policy_folder`), so a resumed learner makes the same choice. No rclpy here.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .config import LearnerConfig
from .learning import learn
from .policy import Policy
from .policy_folder import PolicyFolder
from .run_store import RunStore, build_datasets

__all__ = ['RUN_PROCEDURE', 'Starts', 'learn_batch']

#: the learner settings that shape the run rather than the learner: a comparison gives every
#: method the same (`run_graph.py --flat` keeps the task file's)
RUN_PROCEDURE = ('independent_starts', 'start_batches')


@dataclass(frozen=True)
class Starts:
    """Which start a batch belongs to, what the update after it learns from, and the choice."""

    count: int = 1     #: S, independent starts (1: none)
    batches: int = 10  #: N, batches of each start before the choice

    @classmethod
    def of(cls, config: LearnerConfig) -> 'Starts':
        return cls(config.independent_starts, config.start_batches)

    @property
    def choosing_batches(self) -> int:
        """The batches run before the choice (0 without starts)."""
        return self.count * self.batches if self.count > 1 else 0

    def start_of(self, batch_id: int) -> int | None:
        """The start batch ``batch_id`` belongs to; None once the choice is made."""
        return batch_id // self.batches if batch_id < self.choosing_batches else None

    def cold(self, batch_id: int) -> bool:
        """Whether the update after ``batch_id`` starts from nothing (a start's first)."""
        return self.start_of(batch_id) is not None and batch_id % self.batches == 0

    def ends_start(self, batch_id: int) -> bool:
        """Whether ``batch_id`` is the last batch of a start."""
        return self.start_of(batch_id) is not None and batch_id % self.batches == \
            self.batches - 1

    def batches_of(self, start: int) -> range:
        return range(start * self.batches, (start + 1) * self.batches)

    def learns_from(self, batch_id: int, chosen: int | None):
        """The batches the update after ``batch_id`` learns from, as a predicate on batch
        ids. Never a later one: a resumed learner may find one on disk, which an uninterrupted
        run had not yet received (with --overlap the executor collects ahead)."""
        if self.choosing_batches == 0:
            return lambda b: b <= batch_id
        start = self.start_of(batch_id)
        if start is not None:
            first = start * self.batches
            return lambda b: first <= b <= batch_id
        own, later = self.batches_of(chosen), self.choosing_batches
        return lambda b: b in own or later <= b <= batch_id

    @staticmethod
    def choose(scores) -> int:
        """The start that is kept: the best score (None: the start has none), the earliest
        on ties."""
        values = [-math.inf if v is None or not math.isfinite(v) else v for v in scores]
        return values.index(max(values))


def learn_batch(store: RunStore, specs, config: LearnerConfig, seed: int, batch_id: int,
                previous: Policy | None, policies: PolicyFolder, last: bool = False) -> Policy:
    """The policy to publish after batch ``batch_id``: one learner update (`learn`, seed
    ``seed + batch_id``, warm-started from ``previous``, the policy published before) on the
    batches of its start, or at a start's end the next start's initial policy or the kept
    start's best policy (module docstring). Without starts: `learn` on every batch. After
    the run's ``last`` batch: the best evaluated policy of the run, the final one (a start's
    end hands over the kept start's best, which is that)."""
    starts = Starts.of(config)
    start = starts.start_of(batch_id)
    version, greedy = store.batch_policy_version(batch_id), store.batch_returns(batch_id)[0]
    if start is not None and not starts.cold(batch_id):  # (a first batch ran the initial)
        # the batch's greedy episode evaluated a policy this start learned
        policies.record_start(start, version, greedy)
    if starts.ends_start(batch_id):  # its own update would never be evaluated: none
        if start + 1 < starts.count:
            return Policy.initial(specs, config)
        scores = [policies.start_score(k) for k in range(starts.count)]
        chosen = starts.choose(scores)
        policies.record_starts(chosen, scores, starts.batches)
        kept = policies.load_start(chosen)
        return kept if kept is not None else Policy.initial(specs, config)
    if last:  # the same: an update after it would never be evaluated
        policies.record(version, greedy)
        best = policies.load()
        if best is not None:
            return best
    chosen = None
    if starts.choosing_batches and start is None:
        choice = policies.starts()
        if choice is None:
            raise ValueError(f'{policies.dir / "starts.json"} is missing or unreadable: it '
                             'names the kept independent start; start the run again')
        chosen = choice['chosen']
    datasets = build_datasets(store, specs, starts.learns_from(batch_id, chosen))
    return learn(datasets, specs, config, seed=seed + batch_id,
                 previous=None if starts.cold(batch_id) else previous)
