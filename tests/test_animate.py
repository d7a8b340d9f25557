"""mt_run/animation.py: one GIF per greedy rollout of a run folder, read from the folder alone."""
import json
import math

from mt_run import animation


def test_one_gif_per_push_with_a_frame_every_tenth_of_a_second(tmp_path):
    from PIL import Image
    (tmp_path / 'evaluation.json').write_text(json.dumps({'template_names': ['m0', 'm1']}))
    for push in ('F10', 'F20'):
        rows = ['t,template,q1,q2,dq1,dq2,u1,u2']
        for k in range(200):  # 2 s: m1 for 0.5 s, then m0
            t = 0.01 * k
            rows.append(f'{t:.2f},{1 if t < 0.5 else 0},{0.1 * math.sin(t)},{0.5 * t},0,0,0,0')
        (tmp_path / f'greedy_rollout_{push}.csv').write_text('\n'.join(rows) + '\n')
    paths = animation.write_animations(tmp_path)
    assert sorted(p.name for p in paths) == ['animation_F10.gif', 'animation_F20.gif']
    with Image.open(paths[0]) as gif:
        assert gif.n_frames == 20, 'the whole 2 s (no long final template), 10 frames a second'
