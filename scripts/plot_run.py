"""Redraw the plots of a run folder: `python scripts/plot_run.py runs/swingup2-...`;
`--animate` also writes a GIF of each greedy rollout (animation*.gif).

Given a saved policy file instead (`plot_run.py RUN/policy/best.npz --animate`), it first
plays the policy's greedy episodes in one process (`mt_run.pure_loop.replay`, the cores of
`run_graph.py TASK --policy FILE`) into a folder beside the file, FILE-replay/, and draws
that. The task comes from the file; the robot and task settings from the run's params.yaml
when the file sits in RUN/policy/, else the task file's defaults with `--set`.
"""
import argparse
import pathlib
import sys

import _env

_env.ensure()

import yaml  # noqa: E402

from mt_run import animation, run_folder  # noqa: E402


def replay_parameters(policy: pathlib.Path, out: pathlib.Path, sets: list[str]) -> dict:
    """The merged node parameters that replay ``policy`` as `run_graph.py --policy` would."""
    from mt_learner.policy import read_policy_file
    from mt_run import parameters
    try:
        _, _, info = read_policy_file(policy)
    except ValueError as error:
        raise SystemExit(f'plot_run.py: {error}') from None
    run_params = policy.parent.parent / 'params.yaml'
    if policy.parent.name == 'policy' and run_params.is_file() and not sets:
        params = parameters.flat_parameters(yaml.safe_load(run_params.read_text()))
        params.update(policy_file=str(policy), max_batches=0, wait_for_policy=False)
        return params
    task = str(info.get('task', '')) if isinstance(info, dict) else ''
    base, flat = task.removesuffix('_flat'), task.endswith('_flat')
    if base not in parameters.task_names(_env.ROOT / 'config'):
        raise SystemExit(f'plot_run.py: {policy} names no known task ({task!r}); replay it '
                         f'with `python scripts/run_graph.py TASK --policy {policy}` instead')
    return parameters.run_parameters(_env.ROOT / 'config', base, policy=policy, flat=flat,
                                     sets=sets)


if __name__ == '__main__':
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('run_dir', type=pathlib.Path, metavar='RUN_DIR_OR_POLICY',
                        help='a folder made by run_graph.py, or a saved policy (.npz)')
    parser.add_argument('--animate', action='store_true',
                        help='also a GIF of each greedy rollout, the template named per frame')
    parser.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                        help='with a policy file: a task or robot parameter, as run_graph.py')
    args = parser.parse_args()
    if args.run_dir.is_file():
        from mt_run import pure_loop
        policy = args.run_dir.resolve()
        out = policy.with_name(policy.stem + '-replay')
        pure_loop.replay(replay_parameters(policy, out, args.set), out)
        print(out)
        args.run_dir = out
    elif args.set:
        sys.exit('plot_run.py: --set applies to a policy file only; a run folder keeps the '
                 'parameters it ran with')
    if not args.run_dir.is_dir():
        sys.exit(f'plot_run.py: {args.run_dir} is neither a folder nor a file; give a run '
                 'folder made by run_graph.py or a saved policy (.npz)')
    for path in run_folder.write_plots(args.run_dir):
        print(path)
    if args.animate:
        for path in animation.write_animations(args.run_dir):
            print(path)
