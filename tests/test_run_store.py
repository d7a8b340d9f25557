"""The learner's transition/episode log: nothing received is lost, replays do not double-count."""
import json

import numpy as np

from mt_learner.run_store import RunStore


def transition(episode, k, batch=0, template=0, **extra):
    record = dict(batch_id=batch, episode_id=episode, env_index=episode, decision_index=k,
                  policy_version=0, template_id=template, greedy=False, state=[0.0, 1.0],
                  params=[0.5], reward=-1.0, duration=0.5, start_time=0.5 * k,
                  next_position=[0.1], next_velocity=[0.2], next_last_effort=[0.0],
                  next_allowed=[0], next_states=[0.1, 0.2], terminal=False, truncated=False,
                  fallen=False, diverged=False)
    record.update(extra)
    return record


def episode(episode_id, n_transitions, batch=0, in_batch=2, greedy=False, ret=-5.0):
    return dict(batch_id=batch, episodes_in_batch=in_batch, episode_id=episode_id,
                env_index=episode_id, policy_version=0, greedy=greedy, condition='start',
                episode_return=ret, duration=1.0, template_sequence=[0] * n_transitions,
                params=[], params_offsets=[], num_transitions=n_transitions, fallen=False,
                diverged=False)


def test_batch_completes_only_when_all_episodes_and_their_transitions_arrived(tmp_path):
    store = RunStore(tmp_path)
    store.add_transition(transition(0, 0))
    store.add_episode(episode(0, 1))
    assert not store.batch_complete(0), 'one of two episodes is still missing'
    store.add_episode(episode(1, 2, greedy=True, ret=-3.0))
    assert not store.batch_complete(0), 'episode 1 announced 2 transitions, none arrived'
    store.add_transition(transition(1, 0))
    store.add_transition(transition(1, 1))
    assert store.batch_complete(0)
    assert store.batch_returns(0) == (-3.0, -5.0)


def test_reopened_store_has_everything_and_replays_are_not_counted_twice(tmp_path):
    store = RunStore(tmp_path)
    for k in range(3):
        store.add_transition(transition(0, k))
    store.add_transition(transition(1, 0, template=1, diverged=True))
    store.close()
    with open(tmp_path / 'data' / 'transitions.jsonl', 'a') as f:
        f.write('{"torn": ')  # a crash in the middle of a write

    messages = []
    again = RunStore(tmp_path, log=messages.append)
    assert len(again.transitions) == 4
    assert any('torn write' in m for m in messages)
    assert again.add_transition(transition(0, 1)) == ''  # the replayed batch sends it again
    assert len(again.transitions) == 4
    assert [r['reward'] for r in again.records_by_template()[0]] == [-1.0, -1.0, -1.0]
    assert 1 not in again.records_by_template(), \
        'diverged transitions are kept on disk, not learned'
    lines = (tmp_path / 'data' / 'transitions.jsonl').read_text().splitlines()
    assert len(lines) == 4


def test_the_greedy_episodes_are_learning_data_too(tmp_path):
    from mt_learner.data import TemplateSpec
    from mt_learner.run_store import build_datasets
    store = RunStore(tmp_path)
    store.add_transition(transition(0, 0, reward=-1.0))
    store.add_transition(transition(1, 0, reward=-3.0, greedy=True))
    specs = [TemplateSpec('m0', 2, np.zeros(1), np.ones(1), np.full(1, 0.5), np.full(1, 0.1),
                          np.ones(2))]
    assert [r['reward'] for r in store.records_by_template()[0]] == [-1.0, -3.0]
    assert list(build_datasets(store, specs)[0].rewards) == [-1.0, -3.0]
    assert len(store.transitions) == 2


def test_each_record_is_on_disk_once_and_unusable_lines_are_quarantined(tmp_path):
    store = RunStore(tmp_path)
    for k in range(2):
        store.add_transition(transition(0, k))
    store.add_transition(transition(0, 1))  # a replay of the same record: not written again
    store.close()
    path = tmp_path / 'data' / 'transitions.jsonl'
    assert len(path.read_text().splitlines()) == 2
    with open(path, 'a') as f:  # an older version replaced records: its last copy counts
        f.write(json.dumps(transition(0, 1, reward=-2.0)) + '\n')
        f.write(json.dumps(transition(0, 2, reward='oops')) + '\n')  # valid JSON, bad value
        f.write('{"not": "a transition"}\n')

    messages = []
    again = RunStore(tmp_path, log=messages.append)
    assert sorted(again.transitions) == [(0, 0), (0, 1)]
    assert again.transitions[(0, 1)]['reward'] == -2.0
    assert len(path.read_text().splitlines()) == 2, 'compacted: one line per record'
    rejected = [json.loads(line) for line in
                (tmp_path / 'data' / 'rejected.jsonl').read_text().splitlines()]
    assert [r['line'] for r in rejected] == [4, 5]
    assert "'reward' holds 'oops'" in rejected[0]['reason']
    assert any('rejected.jsonl' in m for m in messages) and any('compacted 1' in m
                                                                 for m in messages)



def test_the_logs_are_append_only_a_record_with_other_content_is_refused(tmp_path):
    """A key on disk is never given other content (a resumed executor that collected a
    learned batch again with another policy, two writers): the record is refused with the
    reason, kept in rejected.jsonl, and what was learned from stays, on disk and in memory.
    The same record again (a replay, NaN included) is no conflict."""
    store = RunStore(tmp_path)
    assert store.add_transition(transition(0, 0, reward=float('nan'), diverged=True)) == ''
    assert store.add_episode(episode(0, 1)) == ''
    assert store.add_transition(transition(0, 0, reward=float('nan'), diverged=True)) == ''
    assert store.add_episode(episode(0, 1)) == ''
    why = store.add_transition(transition(0, 0, reward=-7.0, policy_version=2))
    assert 'transition (0, 0) is on disk already with other content' in why
    assert 'episode 0 is on disk already' in store.add_episode(episode(0, 1, ret=-1.0))
    store.close()
    data = tmp_path / 'data'
    assert len((data / 'transitions.jsonl').read_text().splitlines()) == 1
    assert len((data / 'episodes.jsonl').read_text().splitlines()) == 1
    again = RunStore(tmp_path)
    assert again.transitions[(0, 0)]['policy_version'] == 0
    assert again.episodes[0]['episode_return'] == -5.0
    rejected = [json.loads(line) for line in (data / 'rejected.jsonl').read_text().splitlines()]
    assert [(r['file'], r['record'].get('reward', r['record'].get('episode_return')))
            for r in rejected] == [('transitions.jsonl', -7.0), ('episodes.jsonl', -1.0)]


def test_refused_records_move_to_rejected_jsonl_and_are_not_missing(tmp_path):
    messages = []
    store = RunStore(tmp_path, log=messages.append)
    for k in range(3):
        store.add_transition(transition(0, k))
    store.add_episode(episode(0, 3, in_batch=1))
    store.add_episode(episode(1, 1, in_batch=1, batch=1))
    entries = store.refuse(lambda r: 'too far' if r['decision_index'] == 1 else '',
                           lambda r: 'no' if r['episode_id'] == 1 else '')
    assert [(e['file'], e['reason']) for e in entries] == [('transitions.jsonl', 'too far'),
                                                          ('episodes.jsonl', 'no')]
    assert [e['line'] for e in entries] == [2, 2], 'each names its line of the log'
    assert store.refused == 2 and any('2 record(s) refused' in m for m in messages)
    assert not store.batch_complete(0) and 1 not in store.batches[1].episodes
    store.add_transition(transition(1, 0, batch=1))  # the logs are appended to as before
    store.close()

    again = RunStore(tmp_path)
    assert sorted(again.transitions) == [(0, 0), (0, 2), (1, 0)]
    assert sorted(again.episodes) == [0]
    assert again.missing_transitions(2) == 0, 'refused and kept in rejected.jsonl: not missing'
    again.close()
    log = tmp_path / 'data' / 'transitions.jsonl'
    log.write_text(''.join(log.read_text().splitlines(keepends=True)[1:]))  # cut short
    assert RunStore(tmp_path).missing_transitions(2) == 1
