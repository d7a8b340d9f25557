"""The fault harness: short graph runs, each struck by one fault (`mt_run.faults`), resumed to
their end and checked. `scripts/chaos.py` is its command line.

Every run is the real launcher (``scripts/run_graph.py``, node processes of its own) on a
small budget. Its fault strikes at a moment named by the run's logs: kill -9 of the
simulator+executor process, of the learner (both found as the launcher's children in /proc)
or of the launcher itself; or a SIGTERM stop and one corrupted line of the data logs. Then
``--resume`` runs it to its end. A kill holds when the curve (wall_s aside), the final greedy
return and the data equal an uninterrupted run's with the same settings (one reference run
per settings); a corruption holds when the line is refused and named (data/rejected.jsonl or
the launcher's one-line refusal names its line) and the run still ends: finished, or refused
before any node starts, without a traceback.

Concurrent runs share the ROS domain, each in a namespace of its own (``chaos_SLOT``: a job
slot), so they never meet; their folders live under one root that the caller removes.
"""
from __future__ import annotations

import concurrent.futures as cf
import os
import pathlib
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass

from mt_run.faults import DATA_FILES, LAUNCHER, Fault, Record, corrupt_file, \
    count_entries, named_refusals
from mt_run.launcher import NODES

POLL = 0.02  #: [s] how often a run's logs are read for the moment of its fault
STOP_TIMEOUT = 60.0  #: [s] for a launcher to stop after its fault, and for its nodes to go


@dataclass(frozen=True)
class Settings:
    """What every run of the harness passes to run_graph.py (``sets``: NAME=VALUE items);
    ``batch_size``: the episodes of one batch these settings give."""
    script: pathlib.Path
    task: str
    iterations: int
    episodes: int
    batch_size: int
    sets: tuple = ()
    domain_id: int | None = None
    timeout: float = 180.0  #: [s] for one launcher to end

    def arguments(self, overlap: bool) -> list[str]:
        return [self.task, '--iterations', str(self.iterations), '--episodes',
                str(self.episodes), *[x for item in self.sets for x in ('--set', item)],
                *(['--overlap'] if overlap else [])]

    def counts(self) -> dict:
        """The entries an uninterrupted run logs of each moment kind that the settings tell
        (its transitions depend on the templates it runs)."""
        return {'episode': self.iterations * self.batch_size, 'row': self.iterations}


def _stat(pid: int | str) -> list[str]:
    """The fields of /proc/PID/stat after the command name: state, ppid, ... ([] if gone)."""
    try:
        return pathlib.Path(f'/proc/{pid}/stat').read_text().rpartition(')')[2].split()
    except OSError:
        return []


def node_processes(launcher_pid: int) -> dict[str, tuple[int, str]]:
    """{process name of `launcher.NODES`: (pid, start time)} of the launcher's children,
    from /proc; the start time tells the process from a later one with its pid."""
    modules = {module: name for name, module in NODES.items()}
    found = {}
    for entry in pathlib.Path('/proc').iterdir():
        stat = _stat(entry.name) if entry.name.isdigit() else []
        if len(stat) < 20 or stat[1] != str(launcher_pid):
            continue
        try:
            argv = (entry / 'cmdline').read_bytes().decode(errors='replace').split('\0')
        except OSError:
            continue  # gone meanwhile
        if '-m' in argv[:-1] and argv[argv.index('-m') + 1] in modules:
            found[modules[argv[argv.index('-m') + 1]]] = (int(entry.name), stat[19])
    return found


def alive(process: tuple[int, str]) -> bool:
    """Whether ``process`` (pid, start time) still runs (a zombie does not)."""
    stat = _stat(process[0])
    return len(stat) >= 20 and stat[19] == process[1] and stat[0] != 'Z'


class Launch:
    """One launcher process of a run, its stdout and stderr in files; ``live`` holds every
    launch not waited for yet (for `stop_all`)."""
    live: set = set()
    lock = threading.Lock()
    stopping = threading.Event()  #: set once the harness is interrupted

    def __init__(self, settings: Settings, args: list[str], log: pathlib.Path):
        env = dict(os.environ)
        env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        domain = [] if settings.domain_id is None else ['--domain-id', str(settings.domain_id)]
        self.log, self.children = log, {}
        with Launch.lock, open(log.with_suffix('.out'), 'w') as out, \
                open(log.with_suffix('.err'), 'w') as err:
            if Launch.stopping.is_set():
                raise RuntimeError('the harness is stopping')
            self.proc = subprocess.Popen([sys.executable, str(settings.script), *args, *domain],
                                         stdout=out, stderr=err, env=env)
            Launch.live.add(self)

    def watch(self) -> dict[str, tuple[int, str]]:
        """The node processes now (remembered, to wait for them once the launcher is gone)."""
        self.children.update(node_processes(self.proc.pid))
        return self.children

    def wait(self, timeout: float) -> int | None:
        """The exit status, or None if it ran out of time (then it is stopped: SIGTERM, then
        SIGKILL of it and its nodes); its nodes are gone afterwards either way."""
        try:
            code = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            code = None
            self.watch()
            self.proc.terminate()
            try:
                self.proc.wait(STOP_TIMEOUT)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        deadline = time.monotonic() + STOP_TIMEOUT
        while any(map(alive, self.children.values())) and time.monotonic() < deadline:
            time.sleep(0.1)
        for process in self.children.values():
            if alive(process):
                os.kill(process[0], signal.SIGKILL)
        with Launch.lock:
            Launch.live.discard(self)
        return code

    def stderr(self) -> str:
        return self.log.with_suffix('.err').read_text(errors='replace')

    @classmethod
    def stop_all(cls) -> None:
        """Stop every launch still running, and start none (the harness was interrupted)."""
        with cls.lock:
            cls.stopping.set()
        for launch in list(cls.live):
            launch.watch()
            launch.proc.send_signal(signal.SIGTERM)
        for launch in list(cls.live):
            launch.wait(0)


def traceback_of(text: str) -> str:
    """The exception line of the first traceback in ``text`` ('' if none)."""
    if 'Traceback (most recent call last)' not in text:
        return ''
    lines = text.split('Traceback (most recent call last)', 1)[1].splitlines()[1:]
    exception = re.compile(r'[A-Za-z_][\w.]*(Error|Exception|Interrupt|Exit)\b')
    return next((line for line in lines if exception.match(line)), 'a traceback')


def log_hint(run_dir: pathlib.Path) -> str:
    """The nodes' first error (a traceback's exception, else an error line), else their
    last refusal ('' if none): why a run went wrong, in a few words."""
    errors, refusals = [], []
    for path in sorted((run_dir / 'logs').glob('*.log')):
        text = path.read_text(errors='replace')
        if traceback_of(text):
            errors.insert(0, f'{path.stem}: {traceback_of(text)[:200]}')
        for line in text.splitlines():
            message = f'{path.stem}: {line.split("]: ", 1)[-1].strip()[:200]}'  # no stamp
            if '[ERROR]' in line:
                errors.append(message)
            elif '[WARN]' in line and ('rejected' in line or 'refused' in line):
                refusals.append(message)
    return (errors[:1] or refusals[-1:] or [''])[0]


class Harness:
    """Runs faults (`run_fault`) against the uninterrupted runs (`reference`, once per
    overlap setting, futures in ``references``); a run starts beside its reference unless
    its moment is a transition, whose count only the reference tells."""

    def __init__(self, settings: Settings, root: pathlib.Path, jobs: int, note):
        self.settings, self.root, self.note = settings, root, note
        (root / 'launches').mkdir(parents=True, exist_ok=True)
        self.slots: queue.Queue = queue.Queue()
        for slot in range(jobs):
            self.slots.put(slot)
        self.references: dict[bool, cf.Future] = {}

    def launch(self, args: list[str], name: str, slot: int) -> Launch:
        """run_graph.py ARGS in job slot ``slot``'s namespace (a resumed run keeps its own)."""
        return Launch(self.settings, [*args, '--namespace', f'chaos_{slot}'] if '--resume'
                      not in args else args, self.root / 'launches' / f'{name}.log')

    def reference(self, overlap: bool) -> Record:
        """The uninterrupted run of these settings (raises RuntimeError if it fails)."""
        slot = self.slots.get()
        try:
            name = 'reference' + ('-overlap' if overlap else '')
            out = self.root / name
            launch = self.launch([*self.settings.arguments(overlap), '--out', str(out)], name,
                                 slot)
            code = launch.wait(self.settings.timeout)
        finally:
            self.slots.put(slot)
        if code != 0:
            raise RuntimeError(f'the uninterrupted run {out} failed (exit {code}): '
                               f'{(traceback_of(launch.stderr()) or log_hint(out))}')
        record = Record.of(out)
        counts = record.counts()
        if any(counts[kind] != n for kind, n in self.settings.counts().items()):
            raise RuntimeError(f'the uninterrupted run {out} logged {counts}, not '
                               f'{self.settings.counts()}')
        return record

    def run_fault(self, fault: Fault) -> tuple[bool, str]:
        """(held, what happened) of one run struck by ``fault``."""
        reference = self.references[fault.overlap]
        counts = self.settings.counts() if fault.moment in self.settings.counts() else \
            reference.result().counts()
        slot = self.slots.get()
        self.note(f'run {fault.number} starts: {fault.describe(counts)}')
        try:
            return self._run_fault(fault, fault.entry(counts), reference, slot)
        finally:
            self.slots.put(slot)

    def _run_fault(self, fault: Fault, entry: int, reference: cf.Future,
                   slot: int) -> tuple[bool, str]:
        name = f'run-{fault.number:03d}'
        out = self.root / name
        first = self.launch([*self.settings.arguments(fault.overlap), '--out', str(out)],
                            f'{name}-1', slot)
        struck, lines = self._strike(first, out, fault, entry)
        if first.wait(STOP_TIMEOUT if struck else self.settings.timeout) is None:
            return False, f'the launcher did not stop within {STOP_TIMEOUT:g} s of the fault'
        line, where = 0, ''
        if fault.action == 'corrupt':
            try:
                line, done = corrupt_file(out / 'data' / fault.target, fault, lines)
            except (OSError, ValueError) as error:
                return False, f'could not corrupt: {error}'
            where = f'line {line} ({done}): '
        resumed = self.launch([self.settings.task, '--resume', str(out)], f'{name}-2', slot)
        code = resumed.wait(self.settings.timeout)
        stderr = resumed.stderr()
        if code is None:
            return False, f'{where}the resumed run did not end within ' \
                f'{self.settings.timeout:g} s ({log_hint(out)})'
        if traceback_of(stderr):
            return False, f'{where}traceback in the resumed launcher: {traceback_of(stderr)}'
        held, text = (self._kill_held(out, code, reference.result()) if fault.action == 'kill'
                      else self._corruption_held(out, code, stderr, fault.target, line))
        return held, where + text + ('' if struck else ' (the run ended before the moment)')

    def _kill_held(self, out: pathlib.Path, code: int, reference: Record) -> tuple[bool, str]:
        if code != 0:
            return False, f'the resumed run exited {code} ({log_hint(out)})'
        found = Record.of(out).differences(reference)
        return not found, '; '.join(found) if found else 'same as uninterrupted'

    def _corruption_held(self, out: pathlib.Path, code: int, stderr: str, name: str,
                         line: int) -> tuple[bool, str]:
        named = named_refusals(out, name, line, stderr)
        rows = len(Record.of(out).curve)
        finished = code == 0 and rows == self.settings.iterations
        last = (stderr.strip().splitlines() or [''])[-1]
        refused = code == 2 and last.startswith('run_graph.py: error:')  # before any node
        if named and (finished or refused):
            return True, f'refused, {named[0][:160]}; ' + (
                'the run finished' if finished else 'the resume was refused')
        ended = 'finished' if finished else \
            f'exited {code} with {rows} of {self.settings.iterations} curve rows ({log_hint(out)})'
        return False, (f'refused ({named[0][:120]}), but the run {ended}' if named
                       else f'not named as refused; the run {ended}')

    def _strike(self, launch: Launch, out: pathlib.Path, fault: Fault,
                entry: int) -> tuple[bool, int | None]:
        """Wait for the moment (the run's ``entry``-th log entry of its kind), then strike.
        (whether it struck: False if the launcher ended first, the lines of a corruption's
        file at the moment: the line is one of these, whatever the stop adds)."""
        deadline = time.monotonic() + self.settings.timeout
        while launch.proc.poll() is None and time.monotonic() < deadline:
            if count_entries(out, fault.moment) >= entry:
                children = launch.watch()  # also to wait for them if the launcher is killed
                if fault.action == 'corrupt':  # a clean stop first: the only fault is the line
                    lines = count_entries(out, DATA_FILES[fault.target])
                    launch.proc.send_signal(signal.SIGTERM)
                    return True, lines
                node = children.get(fault.target, (None,))[0]
                pid = launch.proc.pid if fault.target == LAUNCHER else node
                if pid is None:
                    return False, None
                os.kill(pid, signal.SIGKILL)
                return True, None
            time.sleep(POLL)
        return False, None


_PRINTING = threading.Lock()


def _note(text: str) -> None:
    """A progress line on stderr, whole (the runs' threads print too)."""
    with _PRINTING:  # one write: a line on stdout in the same terminal never splits it
        sys.stderr.write(text + '\n')
        sys.stderr.flush()


def run_chaos(settings: Settings, faults: list[Fault], root: pathlib.Path, jobs: int,
              say=print, note=None) -> int:
    """Run ``faults``, one line each through ``say`` (progress through ``note``); returns
    how many held. Runs ``jobs`` at a time; an interrupt stops every launcher."""
    note = note or _note
    harness = Harness(settings, root, jobs, note)
    total, held = len(faults), 0
    pool = cf.ThreadPoolExecutor(jobs + 1)  # a thread more: a run waiting for its reference
    started = time.monotonic()

    def reported(overlap: bool, future: cf.Future) -> None:
        if not future.exception():
            counts = future.result().counts()
            note(f'reference{" --overlap" if overlap else ""}: {counts["transition"]} '
                 f'transitions, {counts["episode"]} episodes, {counts["row"]} curve rows, '
                 f'final {future.result().final} ({time.monotonic() - started:.0f} s)')
    try:
        needed = sorted({f.overlap for f in faults})
        note(f'{total} runs of {" ".join(settings.arguments(False))}, {jobs} at a time, and '
             'first the uninterrupted ' + ' and '.join('--overlap' if o else 'plain' for o in
                                                        needed) + ' run ...')
        for overlap in needed:
            future = harness.references[overlap] = pool.submit(harness.reference, overlap)
            future.add_done_callback(lambda f, o=overlap: reported(o, f))
        futures = {pool.submit(harness.run_fault, fault): fault for fault in faults}
        for done, future in enumerate(cf.as_completed(futures), 1):
            fault = futures[future]
            ok, text = future.result()
            held += ok
            counts = harness.references[fault.overlap].result().counts()
            with _PRINTING:
                say(f'run {fault.number:3d}  {fault.describe(counts)}: '
                    + ('held' if ok else 'FAILED') + f': {text}')
            note(f'[{done}/{total} done, {held} held, {time.monotonic() - started:.0f} s]')
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        Launch.stop_all()
        raise
    finally:
        pool.shutdown(wait=True)
    return held
