"""The fault harness (mt_run/faults.py, mt_run/chaos.py, scripts/chaos.py): the faults it
draws and how it reads a run, then a short form of it on real graph runs."""
import json
import math
import os
import random
import re
import subprocess
import sys

import pytest

from mt_run import chaos, faults
from mt_run.faults import Fault, Record

from conftest import ROOT, script, script_env
from test_run_store import episode, transition


def test_the_same_seed_draws_the_same_faults_and_all_kinds_come_up():
    drawn = faults.draw_faults(3, 200)
    assert drawn == faults.draw_faults(3, 200) and drawn != faults.draw_faults(4, 200)
    assert {f.target for f in drawn} == {*faults.KILL_TARGETS, *faults.DATA_FILES}
    assert {f.corruption for f in drawn if f.action == 'corrupt'} == set(faults.CORRUPTIONS)
    assert {f.moment for f in drawn} == set(faults.MOMENT_FILES)
    assert {f.overlap for f in drawn} == {False, True}
    assert not any(f.overlap for f in faults.draw_faults(3, 20, overlap='off'))
    counts = {'transition': 40, 'episode': 16, 'row': 4}
    assert all(1 <= f.entry(counts) <= counts[f.moment] for f in drawn)


@pytest.mark.parametrize('choice', range(8))
@pytest.mark.parametrize('corruption', faults.CORRUPTIONS)
@pytest.mark.parametrize('name', sorted(faults.DATA_FILES))
def test_every_corruption_makes_the_record_wrong(name, corruption, choice):
    original = transition(3, 1, template=1, next_allowed=[0, 1], next_states=[0.1, 0.2] * 2) \
        if name == 'transitions.jsonl' else \
        dict(episode(3, 2), params=[0.5, 1.0], params_offsets=[0, 1, 2], template_sequence=[0, 1])
    line, done = faults.corrupt_line(json.dumps(original), name, corruption,
                                     random.Random(choice))
    assert done
    if corruption == 'truncate':
        with pytest.raises(json.JSONDecodeError):
            json.loads(line)
        return
    record = json.loads(line)
    changed = {k for k in original if record.get(k) != original[k]}
    assert len(changed) == 1, (done, changed)
    field, = changed
    if corruption == 'drop':
        assert field not in record
    elif corruption in ('nan', 'huge'):
        values = record[field] if isinstance(record[field], list) else [record[field]]
        assert any(math.isnan(v) if corruption == 'nan' else v == 1e308 for v in values)
    elif corruption == 'size':
        assert abs(len(record[field]) - len(original[field])) == 1
    else:
        values = record[field] if isinstance(record[field], list) else [record[field]]
        assert max(values) >= 99


def test_a_corrupted_file_keeps_its_other_lines_and_spares_diverged_records_a_nan(tmp_path):
    """One line is corrupted, one there at the moment of the fault, and a NaN only where a
    record not marked diverged makes it wrong."""
    path = tmp_path / 'transitions.jsonl'
    records = [transition(0, 0, diverged=True), transition(0, 1), transition(1, 0, diverged=True)]
    path.write_text(''.join(json.dumps(r) + '\n' for r in records))
    fault = Fault(1, False, 'corrupt', 'transitions.jsonl', 'row', 1.0, 'nan', 0.99, 5)
    line, done = faults.corrupt_file(path, fault)
    lines = path.read_text().splitlines(keepends=True)
    assert line == 2 and 'nan' in done and len(lines) == 3 and lines[1].endswith('\n')
    assert [json.loads(x) for k, x in enumerate(lines) if k != 1] == [records[0], records[2]]
    with pytest.raises(ValueError, match='no line to corrupt'):
        faults.corrupt_file(path, fault, within=1)  # the lines there at the moment: one
    truncate = Fault(1, False, 'corrupt', 'transitions.jsonl', 'row', 1.0, 'truncate', 0.99, 5)
    assert faults.corrupt_file(path, truncate, within=1)[0] == 1


def write_run(folder, rows, final, transitions, episodes):
    (folder / 'data').mkdir(parents=True)
    (folder / 'learning_curve.csv').write_text(
        'iteration,episodes,greedy_return,mean_return,wall_s\n'
        + ''.join(f'{k},{4 * k},{ret},-5,{k * 1.7:.2f}\n' for k, ret in enumerate(rows, 1)))
    (folder / 'summary.json').write_text(json.dumps({'final_greedy_return': final}))
    for name, records in (('transitions.jsonl', transitions), ('episodes.jsonl', episodes)):
        (folder / 'data' / name).write_text(''.join(json.dumps(r) + '\n' for r in records))
    return Record.of(folder)


def test_a_run_is_read_against_the_uninterrupted_one_wall_time_aside(tmp_path):
    data = [transition(0, 0), transition(0, 1)], [episode(0, 2)]
    reference = write_run(tmp_path / 'a', [-13.1, -12.0], -11.5, *data)
    assert reference.counts() == {'transition': 2, 'episode': 1, 'row': 2}
    write_run(tmp_path / 'b', [-13.1, -12.0], -11.5,
                     [transition(0, 0, reward=-3.0), *data[0]], data[1])  # the last copy wins
    (tmp_path / 'b' / 'learning_curve.csv').write_text(
        (tmp_path / 'b' / 'learning_curve.csv').read_text().replace('1.70', '9.99'))
    assert Record.of(tmp_path / 'b').differences(reference) == []
    other = write_run(tmp_path / 'c', [-13.1, -12.5, -12.0], -11.0,
                      [transition(0, 0), transition(0, 1, reward=-2.0), transition(1, 0)], [])
    found = other.differences(reference)
    assert found[0] == '3 curve rows, not 2'
    assert found[1].startswith('curve row 2 is iteration 2 episodes 8 greedy_return -12.5')
    assert found[2] == 'final greedy return -11.0, not -11.5'
    assert found[3:] == [
        "1 of 2 records of transitions.jsonl extra (first: {'episode_id': 1, "
        "'decision_index': 0})",
        "1 of 2 records of transitions.jsonl with other content (first: {'episode_id': 0, "
        "'decision_index': 1})",
        "1 of 1 records of episodes.jsonl missing (first: {'episode_id': 0})"]


def test_a_refused_line_is_named_by_the_rejected_log_or_the_launchers_refusal(tmp_path):
    (tmp_path / 'data').mkdir()
    (tmp_path / 'data' / 'rejected.jsonl').write_text(json.dumps(
        {'file': 'transitions.jsonl', 'line': 7, 'reason': 'not JSON', 'record': '{'}) + '\n')
    assert faults.named_refusals(tmp_path, 'transitions.jsonl', 7, '') == [
        'rejected.jsonl: not JSON']
    assert faults.named_refusals(tmp_path, 'transitions.jsonl', 6, '') == []
    assert faults.named_refusals(tmp_path, 'episodes.jsonl', 7, '') == []
    refusal = 'run_graph.py: error: data/episodes.jsonl line 3: NaN episode_return'
    assert faults.named_refusals(tmp_path, 'episodes.jsonl', 3, f'resuming\n{refusal}\n') == [
        f'launcher: {refusal}']
    assert faults.named_refusals(tmp_path, 'episodes.jsonl', 3, refusal.replace('3', '31')) == []


def test_the_node_processes_are_found_as_the_launchers_children():
    sleeper = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)', '-m',
                                'mt_learner.learner_node'])
    try:
        found = chaos.node_processes(os.getpid())
        assert list(found) == ['mt_learner'] and found['mt_learner'][0] == sleeper.pid
        assert chaos.alive(found['mt_learner'])
        assert not chaos.alive((sleeper.pid, 'another start time'))
    finally:
        sleeper.kill()
        sleeper.wait()
    assert not chaos.alive(found['mt_learner']) and chaos.node_processes(os.getpid()) == {}


def test_why_a_run_failed_is_read_off_its_logs(tmp_path):
    assert chaos.traceback_of('resuming\n') == ''
    assert chaos.traceback_of('a\nTraceback (most recent call last):\n  File "x", line 1\n'
                              '    f()\nIndexError: index 99 is out of bounds\nb\n') == \
        'IndexError: index 99 is out of bounds'
    (tmp_path / 'logs').mkdir()
    log = tmp_path / 'logs' / 'mt_learner.log'
    log.write_text('[WARN] [1.5] [mt_learner]: rejected transition (episode 1, decision 0): x\n')
    assert chaos.log_hint(tmp_path) == 'mt_learner: rejected transition (episode 1, decision 0): x'
    log.write_text(log.read_text() + '[ERROR] [2.5] [mt_learner]: update for batch 2 failed\n'
                   '[ERROR] [3.5] [mt_learner]: update for batch 3 failed\n')
    assert chaos.log_hint(tmp_path) == 'mt_learner: update for batch 2 failed'


def test_bad_choices_are_refused_with_one_line(tmp_path):
    (tmp_path / 'x').mkdir()
    (tmp_path / 'x' / 'f').write_text('')
    for args, message in ((['--runs', '0'], '--runs must be >= 1'),
                          (['--out', str(tmp_path / 'x')], 'is not empty'),
                          (['--set', 'c2'], '--set expects NAME=VALUE')):
        result = subprocess.run(script('chaos', *args), capture_output=True, text=True,
                                timeout=120)
        assert result.returncode == 2 and message in result.stderr, result.stderr
        assert 'Traceback' not in result.stderr


#: three faults that today's code survives: kill -9 of the launcher (at episode 6 of 6),
#: a truncated transition line, kill -9 of the learner (at episode 4 of 6)
CI_SEED = 113


def test_a_short_chaos_run_holds_and_leaves_no_process(tmp_path):
    out = tmp_path / 'chaos'
    result = subprocess.run(
        script('chaos', '--runs', '3', '--seed', CI_SEED, '--jobs', '4', '--iterations', '2',
               '--episodes', '2', '--set', 'balance_duration=1.0', '--overlap', 'off',
               '--out', out),
        capture_output=True, text=True, timeout=900, env=script_env(59), cwd=ROOT)
    lines = result.stdout.splitlines()
    assert result.returncode == 0 and lines[-1] == f'3 of 3 held (runs in {out})', \
        result.stdout + result.stderr[-3000:]
    runs = sorted(re.match(r'run +(\d+)  (.+?) at .*: held: ', line).groups()
                  for line in lines[:-1])
    assert runs == [('1', 'kill -9 launcher'), ('2', 'corrupt transitions.jsonl (truncate)'),
                    ('3', 'kill -9 mt_learner')]
    leftovers = [p for p in os.listdir('/proc') if p.isdigit() and str(out).encode() in
                 _cmdline(p)]
    assert leftovers == [], 'processes of the chaos runs are left'


def _cmdline(pid: str) -> bytes:
    try:
        with open(f'/proc/{pid}/cmdline', 'rb') as f:
            return f.read()
    except OSError:
        return b''
