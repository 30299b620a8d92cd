"""Fleet runs: serial and Dask give the same results bit for bit, a dead worker's log is re-run to the
same result, a bad log is reported and the others go on, an interrupted campaign resumes.

Oracle: the serial in-process run of the same deterministic per-log function (for bit identity),
and the journal's own record (for what ran).  Logs: small candump files written here (or the
committed data_samples/ logs when they exist)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import cloudpickle
import numpy as np
import pytest

from logtools.cache import DirectoryJournal
from pipelines.fleet import FleetError, FleetTask, MemoryJournal, run_fleet

# The per-log functions below live in this test module, which workers cannot import: ship them by value.
cloudpickle.register_pickle_by_value(sys.modules[__name__])


def frame_summary(path: str) -> dict[str, float]:
    """A deterministic, arithmetic-heavy per-log result: the frames read through logtools, then
    sums whose value depends on the order of floating-point operations."""
    from logtools import read_frames

    frames = read_frames(path)
    payload = frames.data[:, :8].astype(np.float64)
    weights = np.sin(frames.time_s)[:, None] * np.linspace(0.1, 1.7, 8)[None, :]
    return {"n_frames": float(len(frames)), "weighted_payload": float((payload * weights).sum()),
            "mean_period_s": float(np.diff(frames.time_s).mean()),
            "cumulative": float(np.cumsum(payload[:, 0] / 7.0).sum())}


def summary_that_kills_its_worker_once(argument: tuple[str, str]) -> dict[str, float]:
    """On the first attempt at the marked log, kill the worker process (as a crash or OOM kill would)."""
    path, marker = argument
    if marker and not os.path.exists(marker):
        Path(marker).write_text("killed once\n")
        os._exit(1)
    return frame_summary(path)


def counting_summary(argument: tuple[str, str]) -> dict[str, float]:
    path, count_dir = argument
    Path(count_dir, Path(path).name).write_text("ran\n")
    return frame_summary(path)


def _write_candump(path: Path, seed: int, n_frames: int = 400) -> Path:
    rng = np.random.default_rng(seed)
    time_s = 1_700_000_000.0 + np.cumsum(rng.uniform(0.001, 0.02, n_frames))
    lines = []
    for t, ident, payload in zip(time_s, rng.choice([0x100, 0x1A0, 0x3F2], n_frames),
                                 rng.integers(0, 256, (n_frames, 8)), strict=True):
        micros = round(t * 1e6)
        lines.append(f"({micros // 1_000_000}.{micros % 1_000_000:06d}) can0 {ident:03X}#"
                     + "".join(f"{b:02X}" for b in payload) + "\n")
    path.write_text("".join(lines))
    return path


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> list[Path]:
    folder = tmp_path_factory.mktemp("fleet_logs")
    return [_write_candump(folder / f"drive_{i:02d}.log", seed=i) for i in range(6)]


def _tasks(paths, make_argument=lambda p: str(p)) -> list[FleetTask]:
    return [FleetTask(p.name, make_argument(p), fingerprint="v1") for p in paths]


@pytest.fixture(scope="module")
def serial_results(logs) -> dict[str, dict[str, float]]:
    outcome = run_fleet(frame_summary, _tasks(logs))
    assert outcome.where == "serial" and not outcome.failures
    return outcome.results


def test_local_cluster_gives_the_serial_results_bit_for_bit(logs, serial_results):
    outcome = run_fleet(frame_summary, _tasks(logs), workers=2)
    assert outcome.where == "local cluster, 2 workers"
    assert list(outcome.results) == list(serial_results)  # task order kept
    # bit for bit: float equality, not a tolerance
    assert outcome.results == serial_results


def test_a_killed_worker_has_its_log_rerun_with_the_same_result(logs, serial_results, tmp_path):
    marker = tmp_path / "killed.marker"
    victim = logs[2].name
    tasks = _tasks(logs, lambda p: (str(p), str(marker) if p.name == victim else ""))
    outcome = run_fleet(summary_that_kills_its_worker_once, tasks, workers=2)
    assert marker.is_file(), "the task did not kill its worker: the test would prove nothing"
    assert not outcome.failures
    assert outcome.results == serial_results


def test_a_bad_log_is_reported_and_the_others_complete(logs, serial_results, tmp_path):
    bad = tmp_path / "broken.log"
    bad.write_text("(1700000000.000000) can0 1A0#0011\nthis is not a candump line\n")
    missing = tmp_path / "absent.log"
    tasks = [*_tasks(logs[:2]), FleetTask("broken.log", str(bad)), FleetTask("absent.log", str(missing))]
    for options in ({}, {"workers": 2}):
        outcome = run_fleet(frame_summary, tasks, **options)
        assert set(outcome.failures) == {"broken.log", "absent.log"}
        assert "broken.log" in outcome.failures["broken.log"]  # the reader's message names the file
        assert "line 2" in outcome.failures["broken.log"]
        assert "absent.log" in outcome.failures["absent.log"]
        assert outcome.results == {k: serial_results[k] for k in (logs[0].name, logs[1].name)}


def test_an_interrupted_campaign_resumes_without_rerunning_done_logs(logs, serial_results, tmp_path):
    journal = DirectoryJournal(tmp_path / "out")
    count_dir = tmp_path / "ran"
    count_dir.mkdir()
    tasks = _tasks(logs, lambda p: (str(p), str(count_dir)))
    finished: list[str] = []

    def interrupt_after_two(outcome) -> None:
        finished.append(outcome.key)
        if len(finished) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_fleet(counting_summary, tasks, journal=journal, progress=interrupt_after_two)
    assert sorted(p.name for p in count_dir.iterdir()) == finished
    for path in count_dir.iterdir():
        path.unlink()

    resumed = run_fleet(counting_summary, tasks, journal=journal)
    assert resumed.n_from_journal == 2 and resumed.n_run == len(logs) - 2
    assert sorted(p.name for p in count_dir.iterdir()) == sorted(set(p.name for p in logs) - set(finished))
    assert resumed.results == serial_results  # results read back from the journal are exact

    # a changed fingerprint (new calibration, new code) runs the log again
    changed = [FleetTask(t.key, t.argument, "v2") if t.key == logs[0].name else t for t in tasks]
    rerun = run_fleet(counting_summary, changed, journal=journal)
    assert rerun.n_run == 1 and rerun.results == serial_results
    assert set(journal.summary()["status"]) == {"done"}


def test_campaign_options_are_checked(logs):
    with pytest.raises(FleetError, match=r"repeated: drive_00\.log"):
        run_fleet(frame_summary, [*_tasks(logs[:1]), *_tasks(logs[:1])])
    with pytest.raises(FleetError, match="not both"):
        run_fleet(frame_summary, _tasks(logs[:1]), workers=2, scheduler="tcp://127.0.0.1:1")
    journal = MemoryJournal()
    assert run_fleet(frame_summary, _tasks(logs[:1]), journal=journal).n_run == 1
    assert run_fleet(frame_summary, _tasks(logs[:1]), journal=journal).n_from_journal == 1
