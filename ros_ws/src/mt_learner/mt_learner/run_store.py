"""The learner's memory: every transition and episode it received, on disk as it arrives.

`data/transitions.jsonl` and `data/episodes.jsonl` in the run folder are append-only logs,
one JSON object per line, flushed per message, so a stopped or crashed learner loses
nothing it had received; `RunStore(run_dir)` reads them back (`--resume`). A transition is
keyed by (episode_id, decision_index), an episode by its episode_id. The logs are
append-only: a resumed executor that replays an unfinished batch sends the same records
again, which are not written twice, and a record whose key is on disk with other content is
refused (`add_transition` says why) and kept in ``data/rejected.jsonl``, never replacing
what was learned from. A file that holds copies (written by an older version) is compacted
when it is read, its last copy kept. A torn last line (crash
mid-write) is dropped with a warning; a line that is not a usable record (bad JSON, a field
missing or of the wrong type) goes to `data/rejected.jsonl` with the reason, and so does a
record that the learner's checks against the template specs refuse (`RunStore.refuse`, once
the specs are known). A refused transition is not missing: `missing_transitions` counts only
those that are nowhere. No rclpy here.
"""
from __future__ import annotations

import json
import pathlib
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

TRANSITION_FIELDS = (
    'batch_id', 'episode_id', 'env_index', 'decision_index', 'policy_version', 'template_id',
    'greedy', 'state', 'params', 'reward', 'duration', 'start_time', 'next_position',
    'next_velocity', 'next_last_effort', 'next_allowed', 'next_states', 'terminal', 'truncated',
    'fallen', 'diverged')
EPISODE_FIELDS = (
    'batch_id', 'episodes_in_batch', 'episode_id', 'env_index', 'policy_version', 'greedy',
    'condition', 'episode_return', 'duration', 'template_sequence', 'params', 'params_offsets',
    'num_transitions', 'fallen', 'diverged')
#: the type of every field: int, bool, float (a JSON number, NaN allowed), str, or a list
_KINDS = {'greedy': bool, 'terminal': bool, 'truncated': bool, 'fallen': bool,
          'diverged': bool, 'reward': float, 'duration': float, 'start_time': float,
          'episode_return': float, 'condition': str, 'state': [float], 'params': [float],
          'next_position': [float], 'next_velocity': [float], 'next_last_effort': [float],
          'next_states': [float], 'next_allowed': [int], 'template_sequence': [int],
          'params_offsets': [int]}


def record_problem(record, fields) -> str:
    """Why ``record`` is not a usable transition/episode record ('' if it is)."""
    if not isinstance(record, dict):
        return 'not a JSON object'
    for name in fields:
        if name not in record:
            return f'field {name!r} is missing'
        kind, value = _KINDS.get(name, int), record[name]
        items = value if isinstance(kind, list) else [value]
        if isinstance(kind, list):
            if not isinstance(value, list):
                return f'field {name!r} must be a list, got {value!r}'
            kind = kind[0]
        for item in items:
            ok = (isinstance(item, bool) if kind is bool else
                  isinstance(item, str) if kind is str else
                  isinstance(item, int) and not isinstance(item, bool) if kind is int else
                  isinstance(item, (int, float)) and not isinstance(item, bool))
            if not ok:
                return f'field {name!r} holds {item!r}, not a {kind.__name__}'
    return ''


def message_to_record(msg, fields) -> dict:
    """A ROS message as a plain JSON-able dict (arrays become lists)."""
    record = {}
    for name in fields:
        value = getattr(msg, name)
        if hasattr(value, 'tolist'):
            value = value.tolist()
        elif isinstance(value, (list, tuple)):
            value = list(value)
        record[name] = value
    return record


def _same_json(a: dict, b: dict) -> bool:
    """Whether two records are the same on disk (NaN != NaN, yet a replayed NaN is no
    conflict)."""
    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


@dataclass
class BatchStatus:
    expected_episodes: int = 0
    episodes: dict = field(default_factory=dict)  # episode_id -> summary record

    def complete(self, transitions_per_episode: dict) -> bool:
        return (self.expected_episodes > 0 and len(self.episodes) >= self.expected_episodes and
                all(transitions_per_episode.get(e, 0) >= s['num_transitions']
                    for e, s in self.episodes.items()))


class RunStore:
    def __init__(self, run_dir: pathlib.Path, log=print):
        self.dir = pathlib.Path(run_dir) / 'data'
        self.dir.mkdir(parents=True, exist_ok=True)
        self.log = log
        self.transitions: dict[tuple[int, int], dict] = {}
        self.episodes: dict[int, dict] = {}
        self.batches: dict[int, BatchStatus] = {}
        self._per_episode: dict[int, int] = {}
        self.refused = 0  #: records this store moved to rejected.jsonl
        for record in self._read('transitions.jsonl', TRANSITION_FIELDS,
                                 lambda r: (r['episode_id'], r['decision_index'])):
            self._add_transition(record)
        for record in self._read('episodes.jsonl', EPISODE_FIELDS, lambda r: r['episode_id']):
            self._add_episode(record)
        self._t_file = open(self.dir / 'transitions.jsonl', 'a')
        self._e_file = open(self.dir / 'episodes.jsonl', 'a')
        self._refused_keys = self._read_refused_keys()

    def _read(self, name: str, fields, key) -> list[dict]:
        """The usable records of a log, each once (the last copy wins); the file is rewritten
        without the torn, unusable and repeated lines, which are reported."""
        path = self.dir / name
        if not path.exists():
            return []
        text = path.read_text()
        lines = text.splitlines()
        if text and not text.endswith('\n'):  # torn last write
            lines = lines[:-1]
            self.log(f'{path}: dropped an incomplete last line (torn write)')
        records, rejected = {}, []
        for number, line in enumerate(lines, 1):
            try:
                record = json.loads(line)
                problem = record_problem(record, fields)
            except json.JSONDecodeError as error:
                record, problem = line, f'not JSON ({error})'
            if problem:
                rejected.append({'file': name, 'line': number, 'reason': problem,
                                 'record': record})
            else:
                records[key(record)] = record  # insertion order: first copy's place
        if rejected:
            self._write_rejected(rejected)
            self.log(f'{path}: {len(rejected)} unusable line(s) moved to rejected.jsonl '
                     f'(first: line {rejected[0]["line"]}, {rejected[0]["reason"]})')
        if len(records) != len(lines) or text and not text.endswith('\n'):
            self._write_log(name, records)
            copies = len(lines) - len(rejected) - len(records)
            if copies:
                self.log(f'{path}: compacted {copies} repeated record(s)')
        return list(records.values())

    def _write_rejected(self, entries: list[dict]) -> None:
        with open(self.dir / 'rejected.jsonl', 'a') as f:
            f.writelines(json.dumps(r) + '\n' for r in entries)
        self.refused += len(entries)

    def _read_refused_keys(self) -> set:
        """The (episode_id, decision_index) of every transition in rejected.jsonl."""
        path, keys = self.dir / 'rejected.jsonl', set()
        for line in path.read_text().splitlines() if path.exists() else ():
            try:
                entry = json.loads(line)
                record = entry['record']
                key = (record['episode_id'], record['decision_index'])
            except (json.JSONDecodeError, TypeError, KeyError):
                continue  # a torn or keyless line names no transition
            if entry.get('file') == 'transitions.jsonl' and \
                    all(isinstance(k, int) for k in key):
                keys.add(key)
        return keys

    def refuse(self, transition_problem, episode_problem) -> list[dict]:
        """Move every stored record for which ``transition_problem(record)`` or
        ``episode_problem(record)`` names a reason to rejected.jsonl, with it, and out of the
        store and its log (rewritten at once). Returns the rejected.jsonl entries."""
        entries = []
        for name, records, problem in (('transitions.jsonl', self.transitions,
                                        transition_problem),
                                       ('episodes.jsonl', self.episodes, episode_problem)):
            # the log holds the records in the store's order, one a line
            refused = {key: (line, reason) for line, (key, record) in
                       enumerate(records.items(), 1) for reason in [problem(record)] if reason}
            if not refused:
                continue
            entries += [{'file': name, 'line': line, 'reason': reason, 'record': records[key]}
                        for key, (line, reason) in refused.items()]
            for key in refused:
                self._remove(name, key)
            self._rewrite(name, records)
        if entries:
            self._write_rejected(entries)
            self._refused_keys |= {(e['record']['episode_id'], e['record']['decision_index'])
                                   for e in entries if e['file'] == 'transitions.jsonl'}
            self.log(f'{self.dir}: {len(entries)} record(s) refused and moved to rejected.jsonl '
                     f'(first: {entries[0]["file"]}, {entries[0]["reason"]})')
        return entries

    def _remove(self, name: str, key) -> None:
        if name == 'transitions.jsonl':
            del self.transitions[key]
            self._per_episode[key[0]] -= 1
            return
        record = self.episodes.pop(key)
        self.batches[record['batch_id']].episodes.pop(key)

    def _write_log(self, name: str, records: dict) -> None:
        path = self.dir / name
        tmp = path.with_name(name + '.tmp')
        tmp.write_text(''.join(json.dumps(r) + '\n' for r in records.values()))
        tmp.replace(path)  # atomic: a crash leaves the old file or the new one

    def _rewrite(self, name: str, records: dict) -> None:
        """Log ``name`` rewritten to hold ``records``, its append handle reopened."""
        attr = '_t_file' if name == 'transitions.jsonl' else '_e_file'
        getattr(self, attr).close()
        self._write_log(name, records)
        setattr(self, attr, open(self.dir / name, 'a'))

    def _add_transition(self, record: dict) -> None:
        key = (record['episode_id'], record['decision_index'])
        if key not in self.transitions:
            self._per_episode[record['episode_id']] = \
                self._per_episode.get(record['episode_id'], 0) + 1
        self.transitions[key] = record

    def _add_episode(self, record: dict) -> None:
        self.episodes[record['episode_id']] = record
        batch = self.batches.setdefault(record['batch_id'], BatchStatus())
        batch.expected_episodes = record['episodes_in_batch']
        batch.episodes[record['episode_id']] = record

    def add_transition(self, record: dict) -> str:
        """Log ``record``: '' once it is on disk (now or before), else why it was refused."""
        key = (record['episode_id'], record['decision_index'])
        return self._log(self._t_file, 'transitions.jsonl', record, self.transitions.get(key),
                         f'transition {key}', self._add_transition)

    def add_episode(self, record: dict) -> str:
        """`add_transition` for an episode summary."""
        return self._log(self._e_file, 'episodes.jsonl', record,
                         self.episodes.get(record['episode_id']),
                         f'episode {record["episode_id"]}', self._add_episode)

    def _log(self, file, name: str, record: dict, logged: dict | None, what: str, add) -> str:
        if logged is not None and (logged == record or _same_json(logged, record)):
            return ''  # a replay of what is on disk already
        if logged is not None:  # append-only: what was learned from stays as it is
            reason = f'{what} is on disk already with other content (data/{name} is append-only)'
            with open(self.dir / 'rejected.jsonl', 'a') as f:
                f.write(json.dumps({'file': name, 'reason': reason, 'record': record}) + '\n')
            return reason
        file.write(json.dumps(record) + '\n')
        file.flush()
        add(record)
        return ''

    def batch_complete(self, batch_id: int) -> bool:
        batch = self.batches.get(batch_id)
        return batch is not None and batch.complete(self._per_episode)

    def missing_transitions(self, before_batch: int) -> int:
        """Transitions that the episodes of batches < ``before_batch`` announce but neither
        the log nor rejected.jsonl holds (0 for a whole log)."""
        refused = Counter(e for e, d in self._refused_keys if (e, d) not in self.transitions)
        return sum(max(0, e['num_transitions'] - self._per_episode.get(e['episode_id'], 0)
                       - refused[e['episode_id']])
                   for e in self.episodes.values() if e['batch_id'] < before_batch)

    def batch_returns(self, batch_id: int) -> tuple[float, float]:
        """(greedy return, mean exploration return) of a batch."""
        episodes = self.batches[batch_id].episodes.values()
        greedy = [e['episode_return'] for e in episodes if e['greedy']]
        explore = [e['episode_return'] for e in episodes if not e['greedy']]
        return (float(np.mean(greedy)) if greedy else float('nan'),
                float(np.mean(explore)) if explore else float('nan'))

    def batch_policy_version(self, batch_id: int) -> int:
        """The policy version the batch's greedy episodes ran with."""
        versions = {e['policy_version'] for e in self.batches[batch_id].episodes.values()
                    if e['greedy']}
        return max(versions) if versions else -1

    def num_episodes(self, through: int) -> int:
        """The episodes of batches 0 .. ``through``: what the run had spent when it learned
        from batch ``through`` (a later batch may be logged already: --overlap, a resume)."""
        return sum(e['batch_id'] <= through for e in self.episodes.values())

    def records_by_template(self, batches=None) -> dict[int, list[dict]]:
        """The transitions to learn from (not diverged; ``batches``: only of the batch ids it
        accepts, a predicate), per template id, in (episode, decision) order: one sort for all
        templates."""
        out = {}
        for key in sorted(self.transitions):
            r = self.transitions[key]
            if not r['diverged'] and (batches is None or batches(r['batch_id'])):
                out.setdefault(r['template_id'], []).append(r)
        return out

    def close(self) -> None:
        for f in (self._t_file, self._e_file):
            f.flush()
            f.close()


def build_datasets(store: RunStore, specs, batches=None) -> list:
    """One `TemplateData` per template from the logged transitions, those of the greedy
    episodes included.

    ``specs`` are the task's `TemplateSpec` (from the executor's /mt/templates): a record's
    ``next_states`` holds its end state in each ``next_allowed`` template's state space, in
    that order, so ``spec.state_dim`` splits it and the learner needs nothing of the task.
    ``batches``: a predicate on batch ids, the batches to learn from (None: all).
    """
    from mt_learner.data import TemplateData

    datasets = []
    by_template = store.records_by_template(batches)
    for p, spec in enumerate(specs):
        rows = by_template.get(p, [])
        if not rows:
            datasets.append(TemplateData.empty(spec, len(specs)))
            continue
        next_states = {k: np.zeros((len(rows), s.state_dim)) for k, s in enumerate(specs)}
        allowed = np.zeros((len(rows), len(specs)), dtype=bool)
        for i, r in enumerate(rows):
            start = 0
            for k in r['next_allowed']:
                allowed[i, k] = True
                next_states[k][i] = r['next_states'][start:start + specs[k].state_dim]
                start += specs[k].state_dim
        column = lambda name, width: np.array(  # noqa: E731
            [r[name] for r in rows], dtype=float).reshape(len(rows), width)
        terminal = np.array([r['terminal'] for r in rows], dtype=bool)
        allowed[terminal] = False
        datasets.append(TemplateData(
            column('state', spec.state_dim), column('params', spec.param_dim),
            column('reward', 1)[:, 0], column('duration', 1)[:, 0], terminal, allowed,
            {k: v for k, v in next_states.items() if allowed[:, k].any()}))
    return datasets

