"""`pipelines demo` as a command: what it writes, what it refuses, how it resumes, and that a stage
whose library is absent is reported as such while the others still run.

Oracles: ``logtools.read_log`` on the same sample log (the printed/serialised signal summary),
the journal (what was re-run), the files on disk.  Runs only the decode stage (seconds); the
full chain runs in `make demo` and in the browser test's calibration-stage fixture."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pandas as pd
import pytest

from pipelines.cli import main as pipelines_main


@pytest.fixture(scope="module")
def small_samples(samples_dir, tmp_path_factory):
    """data_samples/ with a manifest of 4 logs (one per format family present), files copied."""
    if not (samples_dir / "manifest.csv").is_file():
        pytest.skip("data_samples/ not generated")
    folder = tmp_path_factory.mktemp("samples")
    manifest = pd.read_csv(samples_dir / "manifest.csv")
    chosen = pd.concat([manifest[manifest["log"].str.endswith(".log")].head(1),
                        manifest[manifest["manoeuvre"] == "launch"].head(2),
                        manifest[manifest["manoeuvre"] == "coastdown"].head(1)])
    for name in ("vehicle.toml", "vehicle.dbc", "signal_map.toml"):
        shutil.copy(samples_dir / name, folder / name)
    for log in chosen["log"]:
        (folder / log).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(samples_dir / log, folder / log)
    chosen.to_csv(folder / "manifest.csv", index=False)
    return folder


def _demo(samples, output, *extra: str) -> int:
    return pipelines_main(["demo", "--samples", str(samples), "-o", str(output), "--stages", "decode", *extra])


def test_demo_writes_report_summary_and_resumes(small_samples, tmp_path, capsys):
    from logtools import read_log

    output = tmp_path / "out"
    assert _demo(small_samples, output) == 0
    printed = capsys.readouterr().out
    assert f"Report: {output / 'report.html'}" in printed
    for name in ("report.html", "report.md", "summary.json"):
        assert (output / name).is_file()
    summary = json.loads((output / "summary.json").read_text())
    decode = summary["stages"][0]
    assert decode["name"] == "decode" and decode["status"] == "done"
    manifest = pd.read_csv(small_samples / "manifest.csv")
    assert [row["log"] for row in decode["data"]["logs"]] == list(manifest["log"])
    # the signal summary is the decoded log's: oracle = read_log on the same file
    first = manifest["log"].iloc[0]
    direct = read_log(small_samples / first, dbc=small_samples / "vehicle.dbc",
                      signal_map=small_samples / "signal_map.toml")
    for row in decode["data"]["first_log_signals"]:
        values = direct[row["signal"]].to_numpy(dtype=float)
        assert row["mean"] == pytest.approx(np.nanmean(values), rel=1e-12, abs=1e-12)  # same numbers, not re-derived
        assert row["max"] == np.nanmax(values)
    # the header names every input's hash, so two reports can be compared
    assert set(summary["header"]) >= {"manifest.csv sha256", "vehicle.dbc sha256", "code version"}

    # a second run into its own folder takes every log from the journal
    assert _demo(small_samples, output) == 0
    capsys.readouterr()
    again = json.loads((output / "summary.json").read_text())["stages"][0]
    assert again["data"]["logs"] == decode["data"]["logs"]
    journal_lines = (output / "journal" / "decode" / "journal.jsonl").read_text().splitlines()
    assert len(journal_lines) == len(manifest)  # nothing was decoded again


def test_demo_refuses_foreign_folders_and_the_samples(small_samples, tmp_path, capsys):
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("do not touch")
    assert _demo(small_samples, foreign) == 2
    assert "was not made by `pipelines demo`" in capsys.readouterr().err
    assert _demo(small_samples, small_samples / "out") == 2
    assert "refusing to write into an input" in capsys.readouterr().err
    assert _demo(tmp_path / "nowhere", tmp_path / "o") == 2
    assert "samples folder not found" in capsys.readouterr().err


def test_a_missing_stage_is_reported_not_faked(small_samples, tmp_path, capsys, monkeypatch):
    import pipelines.cli.demo as demo

    real = demo._available
    monkeypatch.setattr(demo, "_available", lambda module: False if module.startswith("calib") else real(module))
    output = tmp_path / "out"
    status = pipelines_main(["demo", "--samples", str(small_samples), "-o", str(output),
                             "--stages", "decode,friction,inertia,replay"])
    assert status == 0  # "not available" is not a failure of the demo
    stages = {s["name"]: s for s in json.loads((output / "summary.json").read_text())["stages"]}
    assert stages["calib friction"]["status"] == "not available"
    assert stages["calib inertia"]["status"] == "not available"
    assert stages["replay"]["status"] == "skipped"  # it needs the calibrations
    assert stages["decode"]["status"] == "done"
    assert "not available" in (output / "report.html").read_text()
