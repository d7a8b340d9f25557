"""The faults of the fault harness (`mt_run.chaos`), and how a run folder is read against an
uninterrupted one. No processes and no rclpy here.

A `Fault` is drawn from the harness's own seed (`draw_faults`): kill -9 of one process of the
graph (the simulator+executor process, the learner, or the launcher), or one corrupted line
of ``data/transitions.jsonl`` or ``data/episodes.jsonl`` (`corrupt_line`: truncated, a value
made NaN or 1e308, a field dropped, a list one value too long or short, an id out of range).
It strikes at a moment named by the run's own logs: once they hold the n-th transition,
episode or learning-curve row, n a drawn fraction of the uninterrupted run's count, so the
same seed draws the same faults on any machine. `Record` is what a run must reproduce: its
learning curve (wall_s aside), its final greedy return and its data.
"""
from __future__ import annotations

import csv
import json
import math
import pathlib
import random
import re
from dataclasses import dataclass

from mt_run.launcher import COMPOSED

LAUNCHER = 'launcher'
KILL_TARGETS = (COMPOSED, 'mt_learner', LAUNCHER)
#: the run folder's logs whose entries name a moment: moment kind -> file
MOMENT_FILES = {'transition': 'data/transitions.jsonl', 'episode': 'data/episodes.jsonl',
                'row': 'learning_curve.csv'}
DATA_FILES = {'transitions.jsonl': 'transition', 'episodes.jsonl': 'episode'}
CORRUPTIONS = ('truncate', 'nan', 'huge', 'drop', 'size', 'id')
#: per data file: the number fields (or lists of numbers) that are never NaN or huge in a
#: record not marked diverged, the lists whose length is fixed by the rest of the record,
#: and the ids with a value out of every range (2 ** 31: the batch ids messages refuse)
NUMBERS = {'transitions.jsonl': ('state', 'params', 'next_states', 'reward', 'duration'),
           'episodes.jsonl': ('episode_return', 'params')}
SIZED = {'transitions.jsonl': ('state', 'params', 'next_states'),
         'episodes.jsonl': ('params', 'template_sequence', 'params_offsets')}
IDS = {'transitions.jsonl': {'template_id': 99, 'next_allowed': 99, 'batch_id': 2 ** 31},
       'episodes.jsonl': {'template_sequence': 99, 'batch_id': 2 ** 31}}
KEYS = {'transitions.jsonl': ('episode_id', 'decision_index'), 'episodes.jsonl': ('episode_id',)}


@dataclass(frozen=True)
class Fault:
    """One run's fault. ``target``: a `KILL_TARGETS` process (action 'kill') or a
    `DATA_FILES` file (action 'corrupt', after a SIGTERM stop at the moment); ``moment``: a
    `MOMENT_FILES` kind, ``at`` in (0, 1]: which of the uninterrupted run's entries of it;
    ``line`` in [0, 1): which line is corrupted, ``choice``: the seed of its field and value."""
    number: int
    overlap: bool
    action: str
    target: str
    moment: str
    at: float
    corruption: str = ''
    line: float = 0.0
    choice: int = 0

    def entry(self, counts: dict) -> int:
        """The moment's entry number, of ``counts`` (the uninterrupted run's, by kind)."""
        return max(1, math.ceil(self.at * counts[self.moment]))

    def describe(self, counts: dict) -> str:
        what = (f'kill -9 {self.target}' if self.action == 'kill' else
                f'corrupt {self.target} ({self.corruption})')
        return (f'{what} at {self.moment} {self.entry(counts)} of {counts[self.moment]}'
                + (' (--overlap)' if self.overlap else ''))


def draw_faults(seed: int, runs: int, overlap: str = 'random') -> list[Fault]:
    """``runs`` faults from ``seed``; ``overlap``: 'off', 'on' or 'random' (per run)."""
    rng = random.Random(seed)
    faults = []
    for number in range(1, runs + 1):
        lag = overlap == 'on' or (overlap == 'random' and rng.random() < 0.5)
        if rng.random() < 0.5:
            target = rng.choice(KILL_TARGETS)
            faults.append(Fault(number, lag, 'kill', target, rng.choice(tuple(MOMENT_FILES)),
                                1.0 - rng.random()))
        else:
            target = rng.choice(tuple(DATA_FILES))
            faults.append(Fault(number, lag, 'corrupt', target,
                                rng.choice((DATA_FILES[target], 'row')), 1.0 - rng.random(),
                                rng.choice(CORRUPTIONS), rng.random(), rng.randrange(2 ** 31)))
    return faults


def count_entries(run_dir: pathlib.Path, kind: str) -> int:
    """How many entries of moment kind ``kind`` the run's log holds (complete lines)."""
    try:
        lines = (run_dir / MOMENT_FILES[kind]).read_bytes().count(b'\n')
    except FileNotFoundError:
        return 0
    return max(0, lines - 1) if kind == 'row' else lines  # the curve has a header


# --- corruption ---------------------------------------------------------------------------

def _usable(line: str, corruption: str) -> bool:
    """Whether ``corruption`` makes ``line`` wrong: a NaN or a huge value is allowed in a
    record marked diverged."""
    if corruption not in ('nan', 'huge'):
        return True
    try:
        return not json.loads(line).get('diverged', False)
    except (ValueError, AttributeError):
        return False


def corrupt_line(line: str, name: str, corruption: str, rng: random.Random) -> tuple[str, str]:
    """(``line``, a record of data file ``name``, made wrong by ``corruption``, what was done)."""
    if corruption == 'truncate':
        return line[:len(line) // 2], f'cut to {len(line) // 2} of {len(line)} characters'
    record = json.loads(line)
    if corruption == 'drop':
        field = rng.choice(sorted(record))
        del record[field]
        return json.dumps(record), f'{field} dropped'
    if corruption in ('nan', 'huge'):
        value = math.nan if corruption == 'nan' else 1e308
        field = rng.choice([f for f in NUMBERS[name] if record.get(f) not in (None, [])])
        if isinstance(record[field], list):
            index = rng.randrange(len(record[field]))
            record[field][index] = value
            field = f'{field}[{index}]'
        else:
            record[field] = value
        return json.dumps(record), f'{field} = {value}'
    if corruption == 'size':
        field = rng.choice(SIZED[name])
        values = record[field]
        if values and rng.random() < 0.5:
            record[field] = values[:-1]
        else:
            record[field] = values + [values[-1] if values else 0]
        return json.dumps(record), f'{field} has {len(record[field])} values, not {len(values)}'
    if corruption == 'id':
        field, value = rng.choice(sorted(IDS[name].items()))
        if isinstance(record[field], list):
            index = rng.randrange(len(record[field])) if record[field] else 0
            record[field] = record[field][:index] + [value] + record[field][index + 1:]
        else:
            record[field] = value
        return json.dumps(record), f'{field} = {record[field]}'
    raise ValueError(f'unknown corruption {corruption!r}; known: {", ".join(CORRUPTIONS)}')


def corrupt_file(path: pathlib.Path, fault: Fault, within: int | None = None) -> tuple[int, str]:
    """Corrupt one line of ``path`` (of its first ``within`` lines) as ``fault`` says; (its
    line number from 1, what was done). Raises ValueError if no line there is one that the
    corruption makes wrong."""
    lines = path.read_text().splitlines(keepends=True)
    candidates = [k for k, line in enumerate(lines[:within])
                  if line.endswith('\n') and _usable(line, fault.corruption)]
    if not candidates:
        raise ValueError(f'{path.name} holds no line to corrupt ({len(lines)} lines)')
    index = candidates[int(fault.line * len(candidates))]
    text, done = corrupt_line(lines[index].rstrip('\n'), path.name, fault.corruption,
                              random.Random(fault.choice))
    lines[index] = text + '\n'  # a complete line: a torn last line would only be dropped
    path.write_text(''.join(lines))
    return index + 1, done


# --- what a run must reproduce ------------------------------------------------------------

@dataclass
class Record:
    """A finished run folder: the curve rows without wall_s, the final greedy return, the
    data records by key (the last copy of a key wins, as `mt_learner.run_store` reads them)
    and the lines of data/rejected.jsonl."""
    curve: list
    final: float | None
    data: dict
    rejected: list

    @classmethod
    def of(cls, run_dir: pathlib.Path) -> 'Record':
        curve = []
        if (run_dir / 'learning_curve.csv').exists():
            with open(run_dir / 'learning_curve.csv', newline='') as f:
                curve = [{k: v for k, v in row.items() if k != 'wall_s'}
                         for row in csv.DictReader(f) if row.get('wall_s')]
        summary = run_dir / 'summary.json'
        final = json.loads(summary.read_text()).get('final_greedy_return') \
            if summary.exists() else None
        data = {name: _records(run_dir / 'data' / name, KEYS[name]) for name in KEYS}
        rejected = _lines(run_dir / 'data' / 'rejected.jsonl')
        return cls(curve, final, data, rejected)

    def counts(self) -> dict:
        """The entries of each moment kind."""
        return {'transition': len(self.data['transitions.jsonl']),
                'episode': len(self.data['episodes.jsonl']), 'row': len(self.curve)}

    def differences(self, reference: 'Record') -> list[str]:
        """What differs from ``reference`` (an uninterrupted run), one phrase a difference."""
        found = []
        if len(self.curve) != len(reference.curve):
            found.append(f'{len(self.curve)} curve rows, not {len(reference.curve)}')
        for k, (row, want) in enumerate(zip(self.curve, reference.curve), 1):
            if row != want:
                found.append(f'curve row {k} is {_row(row)}, not {_row(want)}')
                break
        if self.final != reference.final:
            found.append(f'final greedy return {self.final}, not {reference.final}')
        for name, want in reference.data.items():
            got = self.data[name]
            for what, keys in (('missing', [k for k in want if k not in got]),
                               ('extra', [k for k in got if k not in want]),
                               ('with other content',
                                [k for k in want if k in got and got[k] != want[k]])):
                if keys:
                    found.append(f'{len(keys)} of {len(want)} records of {name} {what} '
                                 f'(first: {dict(zip(KEYS[name], keys[0]))})')
        if self.rejected:
            found.append(f'{len(self.rejected)} line(s) in data/rejected.jsonl '
                         f'(first: {self.rejected[0][:120]})')
        return found


def _row(row: dict) -> str:
    return ' '.join(f'{k} {v}' for k, v in row.items())


def _lines(path: pathlib.Path) -> list[str]:
    return path.read_text().splitlines() if path.exists() else []


def _records(path: pathlib.Path, key: tuple) -> dict:
    """{key: the record as canonical JSON} of a data log; torn or broken lines are skipped
    (a resumed run drops them)."""
    records = {}
    for line in _lines(path):
        try:
            record = json.loads(line)
            records[tuple(record[k] for k in key)] = json.dumps(record, sort_keys=True)
        except (ValueError, KeyError, TypeError):
            continue
    return records


def named_refusals(run_dir: pathlib.Path, name: str, line: int, stderr: str) -> list[str]:
    """Where the run names line ``line`` of data file ``name`` as refused, with a reason:
    an entry of data/rejected.jsonl, or the launcher's refusal (its last line of stderr)."""
    found = []
    for text in _lines(run_dir / 'data' / 'rejected.jsonl'):
        try:
            entry = json.loads(text)
        except ValueError:
            continue
        if str(entry.get('file', '')).endswith(name) and entry.get('line') == line \
                and entry.get('reason'):
            found.append(f'rejected.jsonl: {entry["reason"]}')
    last = stderr.strip().splitlines()[-1] if stderr.strip() else ''
    if name in last and re.search(rf'\bline {line}\b', last):
        found.append(f'launcher: {last}')
    return found
