"""The fleet replay is the replay: `pipelines replay` in one process and the same campaign as one
Dask task per log on a LocalCluster(2 workers) give the same estimates bit for bit.

Oracle: the `pipelines replay` command's own estimates.csv on the same manifest and calibration.
Inputs: a subset of data_samples/ (4 launches + the constant-acceleration runs the replay uses for
the engine inertia; nothing is written into data_samples/), calibrated by `calib friction` and
`calib inertia` on the whole sample campaign."""

from __future__ import annotations

import contextlib
import io
import json

import pandas as pd
import pytest

from calib.cli import main as calib_main
from pipelines.cli import main as pipelines_main


@pytest.fixture(scope="module")
def campaign(samples_dir, tmp_path_factory):
    if not (samples_dir / "manifest.csv").is_file():
        pytest.skip("data_samples/ not generated")
    folder = tmp_path_factory.mktemp("fleet_replay")
    friction, inertia = folder / "friction.toml", folder / "inertia.toml"
    vehicle = samples_dir / "vehicle.toml"
    with contextlib.redirect_stdout(io.StringIO()):
        assert calib_main(["friction", str(samples_dir / "manifest.csv"), "--vehicle", str(vehicle),
                           "-o", str(friction)]) == 0
        assert calib_main(["inertia", str(samples_dir / "manifest.csv"), "--vehicle", str(vehicle),
                           "--friction", str(friction), "-o", str(inertia)]) == 0
    manifest = pd.read_csv(samples_dir / "manifest.csv")
    subset = pd.concat([manifest[manifest["manoeuvre"] == "launch"].iloc[[0, 5, 12, 18]],
                        manifest[manifest["manoeuvre"] == "constant_accel"]])
    # a samples folder of our own: links to the committed files, and the subset as its manifest
    view = folder / "samples"
    view.mkdir()
    for item in samples_dir.iterdir():
        if item.name != "manifest.csv" and not item.name.startswith("."):
            (view / item.name).symlink_to(item)
    subset.to_csv(view / "manifest.csv", index=False)
    return {"samples": view, "manifest": view / "manifest.csv", "vehicle": vehicle, "friction": friction,
            "inertia": inertia, "folder": folder, "n_replayed": 4}


def test_replay_as_a_fleet_equals_the_replay_command(campaign):
    pytest.importorskip("distributed")  # the cluster extra (make test installs it)
    out_command = campaign["folder"] / "command"
    with contextlib.redirect_stdout(io.StringIO()) as printed:
        status = pipelines_main(["replay", str(campaign["manifest"]), "--vehicle", str(campaign["vehicle"]),
                                 "--friction", str(campaign["friction"]), "--inertia", str(campaign["inertia"]),
                                 "-o", str(out_command), "--json"])
    assert status == 0
    command_json = json.loads(printed.getvalue())

    out_fleet = campaign["folder"] / "fleet"
    argv = ["fleet-replay", str(campaign["manifest"]), "--vehicle", str(campaign["vehicle"]),
            "--friction", str(campaign["friction"]), "--inertia", str(campaign["inertia"]),
            "-o", str(out_fleet), "--workers", "2", "--json"]
    with contextlib.redirect_stdout(io.StringIO()) as printed:
        assert pipelines_main(argv) == 0
    fleet_json = json.loads(printed.getvalue())
    assert "local cluster, 2 workers" in (out_fleet / "table2.md").read_text()

    by_command = pd.read_csv(out_command / "estimates.csv")
    by_fleet = pd.read_csv(out_fleet / "estimates.csv")
    assert by_command["log"].nunique() == campaign["n_replayed"]
    pd.testing.assert_frame_equal(by_fleet, by_command, check_exact=True)  # bit for bit, not a tolerance
    assert fleet_json["table"] == command_json["table"]

    # the same command again resumes: every log from the journal, serially, the same estimates
    with contextlib.redirect_stdout(io.StringIO()) as printed:
        assert pipelines_main([*argv[:-3], "--json"]) == 0
    assert "serial, 4 logs from the journal" in (out_fleet / "table2.md").read_text()
    pd.testing.assert_frame_equal(pd.read_csv(out_fleet / "estimates.csv"), by_command, check_exact=True)
