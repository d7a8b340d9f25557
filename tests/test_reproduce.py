"""scripts/reproduce.py (mt_run/report.py) end to end at its tiny scale: every figure and every
claim row."""
import json
import pathlib
import re
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
FIGURES = ('fig1_swingup1_torques.png', 'fig2_swingup1_curves.png', 'fig3_sensitivity.png',
           'fig4_swingup2.png', 'fig5_curves_2link.png', 'fig6_balance2.png',
           'fig6b_boundary.png', 'fig7_peer.png', 'fig8_generalise.png')
CLAIMS = ('number of torque peaks depends on c2',
          'Tree needs fewer episodes than Gauss (c2 = 0.025)',
          'Tree needs fewer episodes than Gauss (c2 = 0.075)',
          'ratio of best greedy returns, swingup1:c2=0.025',
          'ratio of best greedy returns, swingup1:c2=0.075',
          'ratio of best greedy returns, swingup2',
          'Robust over a wide range of lambda and n_min', 'Ankle strategy for small pushes',
          'ankle-hip strategy starts at about 17.5 N s', 'against CMA-ES, swingup1:c2=0.025',
          'against CMA-ES, swingup2', 'fraction of the optimum, swingup1:c2=0.005',
          'fraction of the optimum, swingup1:c2=0.025',
          'fraction of the optimum, swingup1:c2=0.075',
          'fraction of the optimum, swingup2')


def test_tiny_report_has_every_figure_and_claim_and_resumes(tmp_path):
    cmd = [sys.executable, str(ROOT / 'scripts' / 'reproduce.py'), '--tiny', '--jobs', '2',
           '--out', str(tmp_path)]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert result.returncode == 0, result.stderr[-4000:]
    report = (tmp_path / 'REPORT.md').read_text()
    for name in FIGURES:
        assert (tmp_path / name).stat().st_size > 10_000, name
        assert f']({name})' in report, name
    claims = json.loads((tmp_path / 'claims.json').read_text())
    assert len(claims) == len(CLAIMS)
    for text in CLAIMS:
        rows = [c for c in claims if text in c['claim']]
        assert len(rows) == 1, text
        assert rows[0]['measured'] and rows[0]['reproduced'], rows[0]
        assert f'| {rows[0]["claim"]} |' in report
    assert re.search(r'Made by `python scripts/reproduce.py --tiny` .* at commit \w+', report)
    section = report.split('## One policy for many situations')[1].split('## Figures')[0]
    for task in ('balance2_random', 'swingup1_random'):
        for method in ('MT-Tree', 'CMA-ES', 'oracle'):
            assert re.search(rf'\| {task} \| {method}[^|]* \| 0 \|', section), (task, method)
        assert f'- {task} seed 0:' in section, 'the targets, met or not'
    # the runs are kept: a second call reuses every one of them and writes the same claims
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert again.returncode == 0, again.stderr[-4000:]
    # 17 runs of the paper's figures, 8 generalisation jobs (MT, CMA-ES per sequence, oracle)
    assert ' ran ' not in again.stderr and again.stderr.count(" reused ") == 17 + 8
    assert json.loads((tmp_path / 'claims.json').read_text()) == claims


def test_full_scale_runs_swingup1_as_the_paper_s_single_run():
    """The report's swingup1 figures are the paper's single learning runs: one start of 30
    iterations at every scale, while other tasks keep their task files' sizes."""
    from mt_run import report
    swingup1 = report.Run('swingup1', ('c2=0.025',), 'mt-tree', 0)
    assert report.size_sets(swingup1, report.FULL) == ['max_batches=30', 'independent_starts=1']
    assert report.size_sets(report.Run('swingup2', (), 'mt-tree', 0), report.FULL) == []
    assert report.size_sets(swingup1, report.QUICK)[:2] == ['max_batches=12',
                                                             'independent_starts=1']
