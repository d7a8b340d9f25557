"""README.md and docs/: the generated results table is current, the README stays a short page
with a working table of contents, and every relative link resolves (mt_run/claims_table.py)."""
import json
import pathlib
import re

import pytest

from mt_run import claims_table

ROOT = pathlib.Path(__file__).resolve().parents[1]
README = ROOT / 'README.md'
DOCS = sorted((ROOT / 'docs').glob('*.md'))
MAX_LINES = 400
LINK = re.compile(r'\[[^\]]*\]\(([^)\s]+)\)')


def anchor(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r'[`*]', '', heading.strip().lower())
    return re.sub(r'[^\w\- ]', '', text).replace(' ', '-')


def headings(text: str) -> list[str]:
    body = re.sub(r'^```.*?^```', '', text, flags=re.S | re.M)  # no '#' comments of code
    return [m[1] for m in re.finditer(r'^#{1,6} (.+)$', body, flags=re.M)]


def links(text: str) -> list[str]:
    body = re.sub(r'^```.*?^```', '', text, flags=re.S | re.M)
    return LINK.findall(re.sub(r'`[^`\n]*`', '', body))


def test_results_table_is_generated_from_claims():
    block = claims_table.render(json.loads((ROOT / 'results' / 'claims.json').read_text()),
                                (ROOT / 'results' / 'REPORT.md').read_text())
    text = README.read_text()
    assert claims_table.replace_block(text, block) == text, \
        'README.md\'s results table is stale: run python scripts/readme_table.py'


def test_robots_table_is_generated_from_the_benchmark():
    from mt_run import robot_variants
    block = robot_variants.readme_block(
        json.loads((ROOT / 'results' / 'robots' / 'robots.json').read_text()))
    text = README.read_text()
    assert claims_table.replace_block(text, block, robot_variants.README_BEGIN,
                                      robot_variants.README_END) == text, \
        'README.md\'s robots table is stale: run python scripts/readme_table.py'


def test_readme_is_short():
    lines = len(README.read_text().splitlines())
    assert lines <= MAX_LINES, f'README.md has {lines} lines (at most {MAX_LINES}): move a topic to docs/'


def test_table_of_contents_lists_every_section():
    text = README.read_text()
    contents = text.split('## Contents', 1)[1].split('\n## ', 1)[0]
    listed = re.findall(r'^- \[[^\]]+\]\(#([^)]+)\)', contents, flags=re.M)
    sections = [anchor(h) for h in re.findall(r'^## (.+)$', text, flags=re.M) if h != 'Contents']
    assert listed == sections, 'the table of contents must list every ## section in order'


@pytest.mark.parametrize('page', [README, *DOCS], ids=lambda p: p.relative_to(ROOT).as_posix())
def test_links_resolve(page):
    text = page.read_text()
    for target in links(text):
        if re.match(r'[a-z]+://', target):
            continue
        path, _, fragment = target.partition('#')
        file = (page.parent / path).resolve() if path else page
        assert file.exists(), f'{page.name} links to {target}, which does not exist'
        if fragment and file.suffix == '.md':
            assert fragment in [anchor(h) for h in headings(file.read_text())], \
                f'{page.name} links to {target}: no such heading'


def test_readme_links_to_every_docs_page():
    linked = {(ROOT / t.partition('#')[0]).resolve() for t in links(README.read_text())}
    assert DOCS and set(DOCS) <= linked, 'every page of docs/ is linked from the README'


def test_block_markers_are_required():
    with pytest.raises(ValueError, match='results:begin'):
        claims_table.replace_block('no markers here', 'table')
    text = f'a\n{claims_table.BEGIN}\nold\n{claims_table.END}\nb\n'
    assert claims_table.replace_block(text, 'new') == \
        f'a\n{claims_table.BEGIN}\nnew\n{claims_table.END}\nb\n'


def test_table_rows_and_unreadable_claims():
    claims = [
        {'claim': 'Final return as a fraction of the optimum, swingup2',
         'measured': '0.79 ± 0.01 (optimum -12.84)'},
        {'claim': '(beyond the paper) MT-LAWER against CMA-ES, swingup2',
         'measured': 'final MT -16.31 ± 0.23, CMA-ES -26.05 (same episodes)'},
        {'claim': 'The ankle-hip strategy starts at about 17.5 N s', 'measured': '16.25 N s'},
    ]
    assert claims_table.table_rows(claims) == [
        ('swingup2', '-12.84', 'MT-Tree', '-16.31 ± 0.23', '--', '0.79 ± 0.01'),
        ('swingup2', '-12.84', 'CMA-ES, one plan', '-26.05', '--', '--')]
    claims[0]['measured'] = 'about 0.8'
    with pytest.raises(ValueError, match='fraction of the optimum, swingup2'):
        claims_table.table_rows(claims)
