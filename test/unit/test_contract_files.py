"""cell_contract.files: atomic writes and the cleanup of temporaries that killed writers leave."""

import os
import subprocess
import sys

import pytest

from cell_contract.files import atomic_write_json, atomic_write_text, remove_stale_temporaries


def test_atomic_write_and_stale_temporary_cleanup(tmp_path):
    target = tmp_path / "summary.json"
    atomic_write_json(target, {"a": 1})
    assert target.read_text() == '{\n  "a": 1\n}\n'
    with pytest.raises(RuntimeError):
        atomic_write_text(target, _RaisingText())
    assert target.read_text().startswith("{") and len(list(tmp_path.iterdir())) == 1  # old file kept, no leftover
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stale = tmp_path / f".agent.pt.tmp-{int(dead.stdout)}"
    live = tmp_path / f".agent.pt.tmp-{os.getpid()}"
    stale.write_bytes(b"half"), live.write_bytes(b"being written")
    assert remove_stale_temporaries(tmp_path) == [stale]
    assert live.exists() and target.exists()


class _RaisingText(str):
    def encode(self, *args, **kwargs):
        raise RuntimeError("writer failed mid-way")


def test_csv_from_dicts_or_sequences(tmp_path):
    from cell_contract.files import atomic_write_csv

    atomic_write_csv(tmp_path / "d.csv", ["a", "b"], [{"a": 1, "b": 2, "extra": 3}])
    atomic_write_csv(tmp_path / "s.csv", ["a", "b"], [[1, 2]])
    atomic_write_csv(tmp_path / "e.csv", ["a", "b"], [])
    assert (tmp_path / "d.csv").read_text() == (tmp_path / "s.csv").read_text() == "a,b\n1,2\n"
    assert (tmp_path / "e.csv").read_text() == "a,b\n"
    assert not [p for p in tmp_path.iterdir() if ".tmp-" in p.name]
