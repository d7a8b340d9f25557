"""The learner's side of a run folder, one step per complete batch (no rclpy).

`BatchLearner` holds what the learner keeps across batches: the data log
(`mt_learner.run_store`), the policy files (`mt_learner.policy_folder`), the learning curve
(`mt_learner.curve`), the newest policy and its version. The learner node and the in-process
loop (`mt_run.pure_loop`) both run a batch through it in two calls:

1. `BatchLearner.step`: one update (`mt_learner.starts.learn_batch`: `learn` with seed
   ``seed + batch_id``, warm-started from the newest policy; independent starts where
   configured) and the policy as (meta, arrays), to publish. No file is written yet. An
   update that fails (ValueError) moves the records that the learner's checks refuse
   (`BatchLearner.screen`) to data/rejected.jsonl and learns from the rest; if none is
   refused, it changes nothing.
2. `BatchLearner.save`: the batch's greedy return recorded (best.npz), the policy file
   written, the curve row appended, then ``timing.jsonl``.

The final policy, the one the run hands the user, is its best evaluated one: given the run's
``max_batches``, the step after the last batch publishes best.npz instead of one more update
that only the final evaluation would judge, and the final evaluation runs it. The CMA-ES
peer keeps the best plan it evaluated by the same rule, so a comparison selects alike.

Why two: the node publishes the policy between them, so the executor starts the next batch
while this process deflates the file on the other core. The curve row still follows the
file, so a learner that dies in between resumes at the previous version and learns this one
again from the same data and seed (the same policy). Started in a folder with a curve, it
resumes at the curve's last version (`latest` reads that policy back).
"""
from __future__ import annotations

import json
import math
import pathlib
import time
from dataclasses import dataclass, field

from .config import LearnerConfig
from .curve import append_row, read_curve, start_curve
from .message_checks import as_message, episode_problem, transition_problem
from .policy import Policy, read_policy_file
from .policy_folder import PolicyFolder
from .run_store import RunStore
from .starts import Starts, learn_batch

__all__ = ['BatchLearner', 'Step']


@dataclass
class Step:
    """One update: the policy it made, and (after `BatchLearner.save`) its batch's figures."""

    batch_id: int
    version: int        #: the policy's version, batch_id + 1
    policy: Policy
    meta: dict          #: the policy as `Policy.to_arrays` gives it, to publish and save
    arrays: dict
    seconds: float      #: [s] wall time of the update
    greedy: float = math.nan   #: the batch's greedy return (the previous policy's evaluation)
    mean: float = math.nan     #: the batch's mean exploration return
    episodes: int = 0          #: episodes of batches 0 .. batch_id
    wall_s: float = 0.0        #: [s] since the run started
    sizes: list = field(default_factory=list)  #: rows per template the update learned from

    def summary(self) -> str:
        """The node's log line of the step."""
        return (f'policy {self.version}: greedy return {self.greedy:.2f}, exploration '
                f'mean {self.mean:.2f}, data {self.sizes}, update {self.seconds:.1f} s')


class BatchLearner:
    """The learner of one run folder (see the module docstring); ``log`` takes the data
    log's warnings; ``origin``: what the policies are learned for (JSON), recorded in their
    files (`PolicyFolder`); ``max_batches``: the run's batches (-1: no last one), after
    which the final policy is handed over."""

    def __init__(self, run_dir, task: str, config: LearnerConfig, seed: int,
                 keep_policy_every: int = 10, log=print, origin: str = '',
                 max_batches: int = -1):
        self.run_dir = pathlib.Path(run_dir)
        self.config, self.seed = config, int(seed)
        self.last_batch = int(max_batches) - 1 if max_batches > 0 else None
        self.policies = PolicyFolder(self.run_dir, task, keep_policy_every, origin)
        self.store = RunStore(self.run_dir, log=log)
        start_curve(self.run_dir)
        learned = read_curve(self.run_dir)
        # the newest row's version (after a gap in batch ids it is more than the row count)
        self.version = int(learned[-1]['iteration']) if learned else 0
        self.wall_offset = float(learned[-1]['wall_s']) if learned else 0.0
        self.started = time.monotonic()
        self.policy: Policy | None = None

    def latest(self) -> tuple[dict, dict]:
        """(meta, arrays) of the newest version's file, which becomes the policy the next
        update starts from; ValueError if it cannot be read."""
        meta, arrays, _ = read_policy_file(self.policies.path(self.version))
        self.policy = Policy.from_arrays(meta, arrays)
        return meta, arrays

    def ready(self, batch_id: int) -> bool:
        """Whether batch ``batch_id`` is complete and not learned yet."""
        return batch_id >= self.version and self.store.batch_complete(batch_id)

    def screen(self, specs) -> int:
        """Check every stored record against the template ``specs`` (`mt_learner.
        message_checks`, as the node checks each message); the refused ones go to
        data/rejected.jsonl. Returns how many. Logged records need it once the specs are
        known: the log may hold anything (an edited line, an older version's record)."""
        return len(self.store.refuse(
            lambda r: transition_problem(as_message(r), specs),
            lambda r: episode_problem(as_message(r), specs, {})))

    def step(self, specs, batch_id: int) -> Step:
        """The update after batch ``batch_id``. If it fails (ValueError) the records that
        `screen` refuses are dropped and it runs again on the rest; if none is, the
        ValueError leaves all as it was."""
        started = time.monotonic()
        try:
            policy = self._learn(specs, batch_id)
        except ValueError as error:
            refused = self.screen(specs)
            if not refused:
                raise
            self.store.log(f'the update after batch {batch_id} failed ({error}); learning '
                           f'again without the {refused} record(s) refused')
            policy = self._learn(specs, batch_id)
        seconds = time.monotonic() - started
        self.policy, self.version = policy, batch_id + 1
        meta, arrays = policy.to_arrays()
        return Step(batch_id, self.version, policy, meta, arrays, seconds)

    def _learn(self, specs, batch_id: int) -> Policy:
        return learn_batch(self.store, specs, self.config, self.seed, batch_id, self.policy,
                           self.policies, last=batch_id == self.last_batch)

    def save(self, step: Step, **timing) -> Step:
        """Record, write and log ``step`` (module docstring); ``timing``: more fields of its
        ``timing.jsonl`` line. Returns ``step`` with its batch's figures filled in."""
        store = self.store
        step.greedy, step.mean = store.batch_returns(step.batch_id)
        # the batch's greedy episode evaluated the policy it ran with: the best so far?
        self.policies.record(store.batch_policy_version(step.batch_id), step.greedy)
        self.policies.save(step.meta, step.arrays, step.version)
        step.wall_s = self.wall_offset + time.monotonic() - self.started
        step.episodes = store.num_episodes(through=step.batch_id)
        append_row(self.run_dir, step.version, step.episodes, step.greedy, step.mean,
                   step.wall_s)
        step.sizes = step.policy.info.get('n_support', [])
        with open(self.run_dir / 'timing.jsonl', 'a') as f:
            f.write(json.dumps({'iteration': step.version, 'update_s': round(step.seconds, 3),
                                'sizes': step.sizes, **timing}) + '\n')
        return step

    def start_note(self, batch_id: int) -> str | None:
        """What the end of an independent start with batch ``batch_id`` did (None if the
        batch ends none)."""
        starts = Starts.of(self.config)
        if not starts.ends_start(batch_id):
            return None
        start = starts.start_of(batch_id)
        kept = self.policies.starts() if start + 1 == starts.count else None
        if kept is None:
            return f'independent start {start} ended; start {start + 1} begins from the ' \
                'initial distributions'
        scores = ', '.join('none' if v is None else f'{v:.2f}' for v in kept['scores'])
        return (f'independent start {start} ended; start {kept["chosen"]} is kept, its best '
                f'policy published (best greedy returns of the starts: {scores})')

    def close(self) -> None:
        self.store.close()
