"""The set-up's numerics pin (scripts/_env.py numerics_env): the same kernels on every x86-64
machine with AVX2, so that a seed gives the same run there."""
import ast
import importlib.util
import os
import pathlib
import platform
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
# _env.py runs before any package is built, so it is a script, not a package module: load it
# from its file (without putting scripts/ on the path, which would let tests import scripts)
_spec = importlib.util.spec_from_file_location('_env', ROOT / 'scripts' / '_env.py')
_env = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_env)

AVX2 = {'sse4_2', 'avx', 'avx2', 'fma'}


def test_pins_numpy_and_openblas_to_avx2_kernels_on_x86():
    assert _env.numerics_env({}, 'x86_64', AVX2 | {'avx512f'}) == _env.NUMERICS


def test_no_pin_where_the_avx2_kernels_cannot_run_or_the_user_opted_out():
    assert _env.numerics_env({}, 'x86_64', {'sse4_2', 'avx'}) == {}   # no AVX2: would crash
    assert _env.numerics_env({}, 'aarch64', set()) == {}
    assert _env.numerics_env({'MT_NATIVE_NUMERICS': '1'}, 'x86_64', AVX2) == {}
    assert _env.numerics_env({'MT_NATIVE_NUMERICS': '0'}, 'x86_64', AVX2) == _env.NUMERICS


def test_a_variable_the_user_set_is_kept():
    env = {'OPENBLAS_CORETYPE': 'Zen'}
    assert _env.numerics_env(env, 'x86_64', AVX2) == {
        'NPY_DISABLE_CPU_FEATURES': _env.NUMERICS['NPY_DISABLE_CPU_FEATURES']}


def test_cpu_flags_read_from_proc_cpuinfo():
    flags = _env.cpu_flags()
    if pathlib.Path('/proc/cpuinfo').exists() and platform.machine() == 'x86_64':
        assert {'sse2', 'fpu'} <= flags
    assert all(isinstance(f, str) and f for f in flags)


UNPINNED = {k: v for k, v in os.environ.items() if k not in _env.NUMERICS}


@pytest.mark.skipif(not _env.numerics_env(UNPINNED, platform.machine(), _env.cpu_flags()),
                    reason='unpinned kernels here (no x86-64 with AVX2, or MT_NATIVE_NUMERICS=1)')
def test_processes_of_the_environment_run_the_pinned_kernels():
    """The tests run inside the environment _env.ensure() made (run_tests.py), and so does
    every process a script starts: numpy dispatches no AVX-512 kernel, OpenBLAS reports
    Haswell for numpy's and for scipy's copy."""
    env = dict(UNPINNED)
    env.update(_env.numerics_env(env, platform.machine(), _env.cpu_flags()))
    code = ('import numpy, scipy.linalg, threadpoolctl\n'
            'from numpy._core._multiarray_umath import __cpu_features__ as f, '
            '__cpu_dispatch__ as d\n'
            'print(sorted(k for k in d if f.get(k)))\n'
            'print(sorted({i["architecture"] for i in threadpoolctl.threadpool_info()'
            ' if i["internal_api"] == "openblas"}))\n')
    out = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True,
                         text=True, check=True).stdout.splitlines()
    assert not any(k.startswith(('X86_V4', 'AVX512')) for k in ast.literal_eval(out[0]))
    assert ast.literal_eval(out[1]) == ['Haswell']
    # and this test process itself was started inside the pinned environment
    for name, value in _env.NUMERICS.items():
        assert os.environ.get(name) == value, (
            f'{name} is {os.environ.get(name)!r} in the test process, not {value!r}: run the '
            'tests with python scripts/run_tests.py (or unset it)')
