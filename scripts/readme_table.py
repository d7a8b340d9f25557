"""The README's results tables: `python scripts/readme_table.py`.

Rewrites the block between `<!-- results:begin -->` and `<!-- results:end -->` in README.md
from results/claims.json (mt_run/claims_table.py renders it), and the one between
`<!-- robots:begin -->` and `<!-- robots:end -->` from results/robots/robots.json
(`mt_run.robot_variants.readme_block`). `--check` writes nothing and exits 1 when a block
differs from what its JSON gives, 0 when both are up to date.
"""
from __future__ import annotations

import argparse
import json
import sys

import _env

_env.ensure()

from mt_run import claims_table, robot_variants  # noqa: E402

README = _env.ROOT / 'README.md'
RESULTS = _env.ROOT / 'results'


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--check', action='store_true',
                        help='only compare: exit 1 when README.md\'s block is out of date')
    args = parser.parse_args()
    try:
        block = claims_table.render(json.loads((RESULTS / 'claims.json').read_text()),
                                    (RESULTS / 'REPORT.md').read_text())
        text = README.read_text()
        new = claims_table.replace_block(text, block)
        robots = robot_variants.readme_block(
            json.loads((RESULTS / 'robots' / 'robots.json').read_text()))
        new = claims_table.replace_block(new, robots, robot_variants.README_BEGIN,
                                         robot_variants.README_END)
    except (OSError, ValueError) as error:
        print(f'readme_table.py: {error}', file=sys.stderr)
        return 2
    if args.check:
        if new != text:
            print('readme_table.py: README.md\'s results tables differ from results/claims.json '
                  'and results/robots/robots.json; run python scripts/readme_table.py',
                  file=sys.stderr)
            return 1
        return 0
    if new != text:
        README.write_text(new)
        print('readme_table.py: rewrote the results tables in README.md')
    return 0


if __name__ == '__main__':
    sys.exit(main())
