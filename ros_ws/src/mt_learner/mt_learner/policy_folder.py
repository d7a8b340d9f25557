"""The policy files of a run folder: every published policy, and the best one so far.

``policy/policy_NNNN.npz`` is written for every version the learner publishes; of the older
ones the first, the newest and every ``keep_every``-th are kept (a late swingup2 policy is
~8 MB; all 50 would be ~200 MB). ``policy/best.npz`` is a copy of the policy whose greedy
evaluation scored best so far, and ``policy/best.json`` says which version that is and its
greedy return: what a user takes home even when learning ends on a worse update. Replay it
with ``run_graph.py TASK --policy RUN/policy/best.npz``. With independent starts
(`mt_learner.starts`) ``policy/start_K.npz`` / ``start_K.json`` are the same for start K's
own greedy evaluations, and ``policy/starts.json`` says which start was kept and why. Every
file's info names its version, its task and, given one, its ``origin``: what the run's
launcher says the policy is learned for (`mt_executor.policy_check.policy_origin`), opaque
here. No rclpy here.
"""
from __future__ import annotations

import json
import math
import pathlib
import shutil

from .policy import Policy, read_policy_file, write_policy_file

__all__ = ['PolicyFolder']


class PolicyFolder:
    """``RUN/policy``: save versions, prune old ones, keep the best (see the module doc)."""

    def __init__(self, run_dir, task: str, keep_every: int = 10, origin: str = ''):
        self.dir = pathlib.Path(run_dir) / 'policy'
        self.dir.mkdir(parents=True, exist_ok=True)
        self.task = task
        self.keep_every = int(keep_every)
        self.info = {'task': task}
        if origin:  # what the policies are learned for (robot, task settings), as JSON
            try:
                self.info['origin'] = json.loads(origin)
            except ValueError:
                raise ValueError(f'the policy origin must be JSON, got {origin[:80]!r}') \
                    from None

    def path(self, version: int) -> pathlib.Path:
        return self.dir / f'policy_{int(version):04d}.npz'

    def save(self, meta: dict, arrays: dict, version: int) -> pathlib.Path:
        """Write policy ``version``; drop the one before the previous unless it is kept.

        The previous version stays: the learning curve gets its row after the file is
        written, so a learner that dies in between resumes at the previous version, whose
        file must still be there to be re-published."""
        path = self.path(version)
        write_policy_file(path, meta, arrays, version=int(version), **self.info)
        older = int(version) - 2
        if older > 1 and self.keep_every > 0 and older % self.keep_every:
            self.path(older).unlink(missing_ok=True)
        return path

    def best(self, name: str = 'best') -> dict | None:
        """``{'version', 'greedy_return', 'file'}`` of the best policy so far (``name``:
        ``best`` for the run, ``start_K`` for independent start K), or None."""
        path = self.dir / f'{name}.json'
        if not path.exists():
            return None
        try:
            best = json.loads(path.read_text())
            return best if math.isfinite(best['greedy_return']) else None
        except (ValueError, KeyError, TypeError):
            return None

    def record(self, version: int, greedy_return: float, name: str = 'best') -> bool:
        """The greedy evaluation of ``version`` scored ``greedy_return``; if it is the best
        so far (and the version's file exists), copy that file to NAME.npz. True if it was."""
        best = self.best(name)
        source = self.path(version)
        if version < 1 or not math.isfinite(greedy_return) or not source.exists():
            return False
        if best is not None and greedy_return <= best['greedy_return']:
            return False
        tmp = self.dir / f'{name}.npz.tmp'
        shutil.copyfile(source, tmp)
        tmp.replace(self.dir / f'{name}.npz')
        (self.dir / f'{name}.json.tmp').write_text(json.dumps(
            {'version': int(version), 'greedy_return': float(greedy_return),
             'file': f'policy/{name}.npz'}))
        (self.dir / f'{name}.json.tmp').replace(self.dir / f'{name}.json')
        return True

    def record_start(self, start: int, version: int, greedy_return: float) -> bool:
        """`record` for independent start ``start``: its best evaluated policy so far."""
        return self.record(version, greedy_return, _start_name(start))

    def start_score(self, start: int) -> float | None:
        """The best greedy return of independent start ``start``'s policies (None: none)."""
        best = self.best(_start_name(start))
        return None if best is None else best['greedy_return']

    def load_start(self, start: int) -> Policy | None:
        """The best evaluated policy of independent start ``start`` (None if none was)."""
        return self.load(_start_name(start))

    def load(self, name: str = 'best') -> Policy | None:
        """The policy NAME.npz (`best`: the run's best evaluated one), None if there is none."""
        path = self.dir / f'{name}.npz'
        if not path.exists():
            return None
        meta, arrays, _ = read_policy_file(path)
        return Policy.from_arrays(meta, arrays)

    def record_starts(self, chosen: int, scores: list, batches: int) -> None:
        """starts.json: the kept start and every start's score (its best greedy return;
        None for a start none of whose evaluated policies has a file)."""
        tmp = self.dir / 'starts.json.tmp'
        tmp.write_text(json.dumps({'chosen': int(chosen), 'start_batches': int(batches),
                                   'scores': [None if s is None else float(s) for s in scores],
                                   'file': f'policy/{_start_name(chosen)}.npz'}))
        tmp.replace(self.dir / 'starts.json')

    def starts(self) -> dict | None:
        """starts.json as a dict, or None if the run made no choice."""
        path = self.dir / 'starts.json'
        try:
            return json.loads(path.read_text()) if path.exists() else None
        except ValueError:
            return None


def _start_name(start: int) -> str:
    return f'start_{int(start)}'
