"""A full disk under the policy's writers, on a real small file system (a tmpfs, filled by a filler file).

A checkpoint or a replay memory that does not fit fails with the disk's own error (ENOSPC, naming the file),
leaves the previous checkpoint whole and loadable, no temporary and no replay file that no agent.pt names; the
run resumes from it once there is space. attempts.csv never keeps a torn row; a run record stops writing at
its first failure.
"""

from __future__ import annotations

import csv
import errno
import io
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from policy_node.agent import AgentConfig, DQNAgent, Transition
from policy_node.attempt_log import ATTEMPT_FIELDS, AttemptLog, FleetRecord, RunRecord
from policy_node.state import Observation
from small_disk import PAGE, fill, small_disk


def observation(i: int) -> Observation:
    rng = np.random.default_rng(i)
    depth = np.zeros((48, 48), np.float32)
    r, c = rng.integers(8, 40, 2)
    depth[r - 4:r + 4, c - 4:c + 4] = 0.04
    return Observation(rng.integers(0, 255, (48, 48, 3), dtype=np.uint8), depth, stamp_ns=i)


def train(agent: DQNAgent, start: int, stop: int) -> DQNAgent:
    for i in range(start, stop):
        state = observation(i)
        agent.learn(Transition(state, agent.decide(state), 1.0, True, observation(i + 1), 0.0, False))
    return agent


def new_agent() -> DQNAgent:
    torch.set_num_threads(1)
    return DQNAgent(AgentConfig(seed=1, batch_size=2, threads=1, learn_threads=1, lr=1e-3))


def replay_bytes(agent: DQNAgent) -> int:
    buffer = io.BytesIO()
    np.savez(buffer, **agent.memory.state_dict())
    return len(buffer.getvalue())


@pytest.mark.parametrize("fills_during", ["replay", "agent"])
def test_a_checkpoint_that_fills_the_disk_fails_clearly_and_the_last_one_resumes(tmp_path, fills_during):
    with small_disk(tmp_path / "disk", "64m") as disk:
        directory = disk / "checkpoints"
        agent = train(new_agent(), 0, 3)
        agent.save(directory, extra={"attempts": 3})
        before = {p.name: p.read_bytes() for p in directory.iterdir()}
        train(agent, 3, 6)
        # "replay": not even the replay file fits; "agent": it does (with pages to spare), agent.pt does not
        filler = fill(disk, leave=0 if fills_during == "replay" else replay_bytes(agent) + 2 * PAGE)
        with pytest.raises(OSError) as failure:
            agent.save(directory, extra={"attempts": 6})
        assert failure.value.errno == errno.ENOSPC
        assert failure.value.filename.startswith(str(directory)), failure.value  # names the file it was writing
        # exactly the previous checkpoint, byte for byte: no temporary, no replay file without its agent.pt
        assert {p.name: p.read_bytes() for p in directory.iterdir()} == before

        filler.unlink()  # space again: the run resumes from the last good checkpoint and goes on
        resumed, extra = DQNAgent.load(directory)
        assert extra == {"attempts": 3} and resumed.steps == 3 and len(resumed.memory) == 3
        assert resumed.optimizer.state_dict()["state"], "the optimizer's state came back"
        train(resumed, 3, 5)
        resumed.save(directory, extra={"attempts": 5})
        again, extra = DQNAgent.load(directory)
        assert extra == {"attempts": 5} and again.steps == 5 and len(again.memory) == 5
        assert len(list(directory.glob("replay-*.npz"))) == 1


def row(action: int) -> dict:
    return {field: f"{field}-{action}" for field in ATTEMPT_FIELDS} | {"action": action, "attempt": action,
                                                                       "q_value": 0.123456789 * action}


def read_rows(path) -> list[dict]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def test_a_full_disk_leaves_no_torn_row_in_attempts_csv(tmp_path):
    with small_disk(tmp_path / "disk", "1m") as disk:
        path = disk / "run" / "attempts.csv"
        log = AttemptLog(path)
        for action in range(1, 4):
            log.write(row(action))
        filler = fill(disk)  # the rows go on into the last page's slack, then one does not fit
        written = 3
        with pytest.raises(OSError) as failure:
            for action in range(4, 10_000):
                log.write(row(action))
                written = action
        assert failure.value.errno == errno.ENOSPC
        assert written < 9_999, "the disk filled"
        print(f"{written - 3} rows went into the full disk's last page before one did not fit ({failure.value})")
        text = path.read_bytes()
        assert text.endswith(b"\r\n"), text[-200:]
        rows = read_rows(path)
        assert [int(r["action"]) for r in rows] == list(range(1, written + 1))
        assert all(None not in r and all(v is not None for v in r.values()) for r in rows), "every row whole"

        filler.unlink()  # space again: the next row follows the last whole one
        log.write(row(written + 1))
        log.close()
        assert [int(r["action"]) for r in read_rows(path)] == list(range(1, written + 2))
        # a resume cuts it back to its checkpoint's action
        resumed = AttemptLog(path, keep_actions=2)
        resumed.close()
        assert [int(r["action"]) for r in read_rows(path)] == [1, 2]


def one_cell_record(run_dir, agent, log):
    cell = SimpleNamespace(actions=0, counts={"attempts": 0, "timeouts": 0, "resets_requested": 0}, max_attempts=0)
    record = RunRecord(run_dir, agent, cell, metrics_block=1, algo_name="", resumed=False, log=log)
    return record, lambda actions: setattr(record, "recorded_actions", actions)


def fleet_record(run_dir, agent, log):
    record = FleetRecord(run_dir, agent, metrics_block=1, algo_name="", resumed_extra=None, log=log)
    return record, lambda actions: setattr(record, "actions", actions)


@pytest.mark.parametrize("make_record", [one_cell_record, fleet_record], ids=["one cell", "fleet"])
def test_a_run_record_writes_nothing_after_its_first_failed_write(tmp_path, make_record):
    """The first failure is kept (the node stops on it) and nothing is written after it, so the files and the
    last checkpoint stay a consistent set to resume from."""
    with small_disk(tmp_path / "disk", "64m") as disk:
        agent = train(new_agent(), 0, 2)
        lines = []
        record, set_actions = make_record(disk / "run", agent, lines.append)
        set_actions(2)
        record.save_checkpoint()
        checkpoint = {p.name: p.read_bytes() for p in record.checkpoint_dir.iterdir()}
        train(agent, 2, 4)
        filler = fill(disk)
        set_actions(4)
        record.save_checkpoint()  # does not fit: kept, not raised
        assert record.failure is not None and record.failure.errno == errno.ENOSPC
        assert any("cannot write the run directory" in line for line in lines), lines
        filler.unlink()
        set_actions(5)
        record.save_checkpoint()  # space again, but the run is stopping: nothing written after the failure
        record.write_metrics()
        record.close()
        assert {p.name: p.read_bytes() for p in record.checkpoint_dir.iterdir()} == checkpoint
        assert not (disk / "run" / "metrics.csv").exists()
