"""The run folder's reports (mt_run/run_folder.py): what a failed write leaves."""
import errno
import json
import os
import pathlib

import pytest

from mt_run import run_folder


def disk_full_for(monkeypatch, name: str) -> None:
    """Writes of files whose name starts with ``name`` fill the disk: half the text is
    written, then OSError(ENOSPC), as a full disk does."""
    write_text = pathlib.Path.write_text

    def full(self, text, *args, **kwargs):
        if not self.name.startswith(name):
            return write_text(self, text, *args, **kwargs)
        write_text(self, text[:len(text) // 2])
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(self))
    monkeypatch.setattr(pathlib.Path, 'write_text', full)


def test_a_full_disk_keeps_the_old_summary_whole_and_raises(tmp_path, monkeypatch):
    old = json.dumps({'task': 'swingup1', 'final_greedy_return': -13.2})
    (tmp_path / 'summary.json').write_text(old)
    disk_full_for(monkeypatch, 'summary.json')
    with pytest.raises(OSError) as error:
        run_folder.write_summary(tmp_path, 'swingup1', {'seed': 0}, wall_s=1.0)
    assert error.value.errno == errno.ENOSPC and error.value.filename == \
        str(tmp_path / 'summary.json')
    assert (tmp_path / 'summary.json').read_text() == old
    assert sorted(p.name for p in tmp_path.iterdir()) == ['summary.json'], 'no temporary file'
    monkeypatch.undo()
    summary = run_folder.write_summary(tmp_path, 'swingup1', {'seed': 0}, wall_s=1.0)
    assert json.loads((tmp_path / 'summary.json').read_text()) == json.loads(
        json.dumps(summary, default=float))
