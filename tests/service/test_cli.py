"""The couplingdx command line: simulate's outputs, and one-line errors with exit code 2."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from service.cli import main


def test_help_exits_zero(capsys):
    assert main(["simulate", "--help"]) == 0
    assert "--offset-mm" in capsys.readouterr().out


def test_simulate_prints_the_harmonic_table(capsys):
    assert main(["simulate"]) == 0
    out = capsys.readouterr().out
    assert "rig paper" in out and "stable (Floquet spectral radius 0.96" in out
    assert "  4 hub    theta" in out and "  5 sleeve y" in out


def test_simulate_json_follows_the_signature_schema(capsys):
    assert main(["simulate", "--format", "json", "--offset-mm", "0.1", "--angle-mrad", "2.2"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["schema"] == "couplingdx.signature/1"
    assert doc["rig"] == "paper" and doc["coupling_model"] == "li-yu-2001"
    assert doc["speed_hz"] == pytest.approx(50.0, rel=1e-5)
    assert doc["excitation"]["offset_m"] == pytest.approx(1e-4)
    assert doc["excitation"]["angle_rad"] == pytest.approx(2.2e-3)
    assert doc["orders"] == list(range(9))
    channel = doc["channels"][0]
    assert set(channel) == {"station", "body", "signal", "unit", "amplitude", "phase_rad"}
    assert doc["solver"]["stable"] is True and 0 < doc["solver"]["floquet_spectral_radius"] < 1


def test_simulate_writes_a_file_and_rotating_channels(tmp_path):
    out = tmp_path / "sig.json"
    assert main(["simulate", "--format", "json", "--rotating", "--unbalance-kgm", "1e-3", "-o", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert {c["signal"] for c in doc["channels"]} == {"x", "y", "theta", "xi", "eta"}
    assert doc["excitation"]["unbalance_stations"] == [2, 7]


def test_simulate_a_toml_rig_and_the_consistent_model(tmp_path, capsys, paper_rig):
    path = tmp_path / "rig.toml"
    paper_rig.to_toml(path)
    assert main(["simulate", "--rig", str(path), "--coupling-model", "consistent", "--format", "json"]) == 0
    assert json.loads(capsys.readouterr().out)["coupling_model"] == "consistent"


def test_unstable_orbit_is_reported(tmp_path, capsys, paper_rig):
    path = tmp_path / "undamped.toml"
    paper_rig.model_copy(update={"torsional_damping_beta_s": 0.0}).to_toml(path)
    assert main(["simulate", "--rig", str(path)]) == 0
    captured = capsys.readouterr()
    assert "UNSTABLE" in captured.out and "warning: the periodic orbit is UNSTABLE" in captured.err


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["simulate", "--rig", "missing.toml"], "cannot read rig configuration 'missing.toml'"),
        (["simulate", "--speed-rpm", "0"], "--speed-rpm=0.0 must be > 0"),
        (["simulate", "--offset-mm", "-1"], "--offset-mm=-1.0 must be a finite number >= 0"),
        (["simulate", "--offset-mm", "abc"], "argument --offset-mm: invalid float value"),
        (["simulate", "--coupling-model", "x"], "argument --coupling-model: invalid choice"),
        (["simulate", "--coupling", "3"], "misalignment.coupling=3 does not exist"),
        (["frobnicate"], "invalid choice: 'frobnicate'"),
    ],
)
def test_bad_input_is_one_line_with_exit_code_2(argv, match, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert match in err and err.count("\n") == 1 and "Traceback" not in err


def test_bad_rig_file_names_the_field(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text("name = 'x'\n[drive]\nstation = 1\n[[sections]]\nstart = 1\nend = 2\n"
                    "length_m = -1\ndiameter_m = 0.1\n[[bearings]]\nstation = 1\nstiffness_n_m = [[1e8, 0], [0, 1e8]]\n"
                    "damping_n_s_m = [[1e3, 0], [0, 1e3]]\n")
    assert main(["simulate", "--rig", str(path)]) == 2
    err = capsys.readouterr().err
    assert "sections.0.length_m: Input should be greater than 0" in err and err.count("\n") == 1


def test_library_build_and_show(tmp_path, capsys):
    out = tmp_path / "lib.cdxlib"
    argv = ["library", "build", "--speed-rpm", "3000", "--offset-mm", "0:0.2:2", "--angle-mrad", "0:4.4:2",
            "--unbalance-kgm", "0:0.001:2", "--workers", "1", "-o", str(out)]
    assert main(argv) == 0
    assert "wrote" in capsys.readouterr().err and out.exists()
    assert main(["library", "show", str(out)]) == 0
    text = capsys.readouterr().out
    assert "points: 8, computed 8" in text and "unbalance 1" in text and "combined_misalignment 2" in text
    assert main(["library", "show", str(out), "--format", "json"]) == 0
    assert json.loads(capsys.readouterr().out)["n_points"] == 8


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["library", "show", "nothing.cdxlib"], "library 'nothing.cdxlib' does not exist"),
        (["library", "build", "--speed-rpm", "1:2", "-o", "x.cdxlib"], "--speed-rpm='1:2' must be VALUE or"),
        (["records", "synth", "-o", "x.txt"], "must end in .json, .npz or .mcap"),
        (["records", "synth", "--torsional", "4,x", "-o", "x.npz"], "--torsional='4,x' must be station numbers"),
        (["records", "evalset", "--speed-rpm", "3000:100", "-o", "d"], "0 < MIN <= MAX"),
    ],
)
def test_library_and_records_errors(argv, match, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert match in err and err.count("\n") == 1


def test_records_synth_and_evalset(tmp_path, capsys):
    out = tmp_path / "rec.json"
    assert main(["records", "synth", "--layout", "lateral", "--duration-s", "0.1", "--sample-rate-hz", "2000",
                 "--seed", "4", "--known-speed", "-o", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["schema"] == "couplingdx.record/1" and len(doc["channels"]) == 9 and doc["speed_hz"] > 0
    truth = json.loads((tmp_path / "rec.json.truth.json").read_text())
    assert truth["condition"] == "combined_misalignment"
    assert main(["records", "evalset", "-n", "2", "-o", str(tmp_path / "set")]) == 0
    assert len((tmp_path / "set" / "truth.jsonl").read_text().splitlines()) == 2


def test_diagnose_a_record_against_a_library(tmp_path, capsys):
    lib = tmp_path / "lib.cdxlib"
    assert main(["library", "build", "--speed-rpm", "2800:3200:2", "--offset-mm", "0", "--angle-mrad", "0",
                 "--basis-step-rpm", "50", "--workers", "1", "-o", str(lib)]) == 0
    rec = tmp_path / "rec.npz"
    assert main(["records", "synth", "--seed", "2", "--duration-s", "1", "--sample-rate-hz", "4000",
                 "-o", str(rec)]) == 0
    capsys.readouterr()
    assert main(["diagnose", str(rec), "--library", str(lib), "--format", "json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["schema"] == "couplingdx.diagnosis/1" and doc["condition"] == "combined_misalignment"
    assert doc["offset_m"]["low"] <= 2e-4 <= doc["offset_m"]["high"]
    assert doc["library"]["path"] == str(lib)
    assert main(["diagnose", str(rec), "--library", str(lib)]) == 0
    assert "COMBINED MISALIGNMENT" in capsys.readouterr().out
    assert main(["diagnose", str(rec), "--exact", "--format", "json"]) == 0
    assert json.loads(capsys.readouterr().out)["library"]["source"].startswith("simulator")


@pytest.mark.parametrize(
    ("content", "match"),
    [(b"", "the record file is empty"), (b"{\"channels\": []}", "malformed record"),
     (b"time_s,a:torsional:4:rad\n0,1\n0.001,1\n0.002,1\n", "cannot estimate the shaft speed")],
)
def test_diagnose_bad_records_exit_2(tmp_path, capsys, content, match):
    rec = tmp_path / "bad.json"
    rec.write_bytes(content)
    assert main(["diagnose", str(rec), "--exact"]) == 2
    err = capsys.readouterr().err
    assert match in err and err.count("\n") == 1


def test_mcap_out_of_simulate_and_synth_and_into_diagnose(tmp_path, capsys):
    from mcap.reader import make_reader

    run = tmp_path / "run.mcap"
    assert main(["simulate", "--duration-s", "0.5", "--sample-rate-hz", "4000", "-o", str(run)]) == 0
    summary = make_reader(run.open("rb"), validate_crcs=True).get_summary()
    topics = {c.topic for c in summary.channels.values()}
    assert "/paper/st4/theta" in topics and "/paper/st4/theta/orders" in topics and "/paper/keyphasor" in topics
    rec = tmp_path / "rec.mcap"
    assert main(["records", "synth", "--seed", "5", "--duration-s", "1", "--sample-rate-hz", "4000",
                 "-o", str(rec)]) == 0
    capsys.readouterr()
    out = tmp_path / "annotated.mcap"
    assert main(["diagnose", str(rec), "--exact", "--format", "json", "--annotate", str(out)]) == 0
    assert json.loads(capsys.readouterr().out)["condition"] == "combined_misalignment"
    metadata = {m.name: m.metadata for m in make_reader(out.open("rb")).iter_metadata()}
    assert metadata["diagnosis"]["condition"] == "combined_misalignment"


def test_keys_go_where_serve_looks_and_can_be_listed_and_revoked(tmp_path, monkeypatch, capsys):
    from service.security import hash_key
    from service.settings import Settings
    from service.storage import open_repository

    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("COUPLINGDX_DATA_DIR", str(tmp_path / "plant"))
    assert main(["keys", "create", "--name", "grafana"]) == 0
    out, err = capsys.readouterr()
    key = out.strip()
    assert str(tmp_path / "plant") in err and "(new: no service has used it yet)" in err
    assert Settings().data_dir == tmp_path / "plant"  # what `couplingdx serve` would use
    repo = open_repository(tmp_path / "plant")
    assert repo.key_exists(hash_key(key)) and not (tmp_path / "couplingdx-data").exists()
    assert main(["keys", "create", "--name", "grafana"]) == 2
    assert "exists already" in capsys.readouterr().err
    assert main(["keys", "list"]) == 0
    out, err = capsys.readouterr()
    assert "grafana" in out and key not in out and "1 keys in" in err
    assert main(["keys", "revoke", "grafana"]) == 0
    assert not repo.key_exists(hash_key(key))
    capsys.readouterr()
    assert main(["keys", "list"]) == 0 and "REVOKED" in capsys.readouterr().out
    assert main(["keys", "revoke", "grafana"]) == 2
    assert "no active API key is named 'grafana'" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["", "   ", "x" * 101, "tab\there"])
def test_a_key_needs_a_real_name(tmp_path, capsys, name):
    assert main(["keys", "create", "--name", name, "--data-dir", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err
    assert "--name" in err and err.count("\n") == 1


def test_serve_on_a_data_directory_in_use_exits_3_with_one_line(tmp_path):
    import os
    import subprocess
    import sys

    from service.storage import lock_data_dir

    fd = lock_data_dir(tmp_path / "data")
    try:
        result = subprocess.run([sys.executable, "-m", "service.cli", "serve", "--data-dir", str(tmp_path / "data"),
                                 "--port", "1"], capture_output=True, text=True, timeout=60,
                                env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])})
    finally:
        os.close(fd)
    assert result.returncode == 3 and len(result.stderr.splitlines()) == 1
    assert f"(pid {os.getpid()})" in json.loads(result.stderr)["msg"]


def test_serve_on_a_database_it_cannot_reach_exits_3_with_one_line(tmp_path):
    import os
    import subprocess
    import sys

    url = "postgresql://nobody@127.0.0.1:1/none"  # nothing listens on port 1
    result = subprocess.run([sys.executable, "-m", "service.cli", "serve", "--data-dir", str(tmp_path / "data"),
                             "--port", "1"], capture_output=True, text=True, timeout=60,
                            env={**os.environ, "COUPLINGDX_DATABASE_URL": url,
                                 "PYTHONPATH": str(Path(__file__).resolve().parents[2])})
    assert result.returncode == 3 and len(result.stderr.splitlines()) == 1, result.stderr
    message = json.loads(result.stderr)["msg"]
    assert "cannot reach the database '127.0.0.1:1/none'" in message and "nobody" not in message
    assert not (tmp_path / "data").exists()  # nothing created


def test_keys_go_to_the_postgres_database_when_the_service_uses_one(tmp_path, monkeypatch, capsys, postgres_url):
    from service.postgres import PostgresRepository
    from service.security import hash_key

    monkeypatch.setenv("COUPLINGDX_DATABASE_URL", postgres_url)
    monkeypatch.setenv("COUPLINGDX_DATA_DIR", str(tmp_path / "unused"))
    assert main(["keys", "create", "--name", "grafana"]) == 0
    out, err = capsys.readouterr()
    assert "database '" in err and "postgres@" not in err and not (tmp_path / "unused").exists()
    repo = PostgresRepository(postgres_url, pool_size=1)
    try:
        assert repo.key_exists(hash_key(out.strip()))
        assert main(["keys", "revoke", "grafana"]) == 0 and not repo.key_exists(hash_key(out.strip()))
    finally:
        repo.close()


def test_keys_on_a_database_it_cannot_reach_is_one_line_and_exit_2_at_once(tmp_path, monkeypatch, capsys):
    import time

    monkeypatch.setenv("COUPLINGDX_DATABASE_URL", "postgresql://nobody:secret@127.0.0.1:1/none")
    started = time.monotonic()
    assert main(["keys", "list"]) == 2
    err = capsys.readouterr().err
    assert time.monotonic() - started < 25  # not the connection pool's 30 s timeout (a generous bound)
    assert err.count("\n") == 1 and "cannot reach the database '127.0.0.1:1/none'" in err and "secret" not in err


def test_diagnose_a_plain_csv_by_the_machine_files_points(tmp_path, capsys):
    """A DAQ export naming its columns by tag, read through the points of a --machine TOML file."""
    fs, speed = 2000.0, 50.0
    t = np.arange(4000) / fs
    x, y = 20e-6 * np.cos(2 * np.pi * speed * t), 20e-6 * np.sin(2 * np.pi * speed * t)
    kp = (np.mod(speed * t, 1.0) < 0.05).astype(float) * 5.0
    rows = np.column_stack([t, x * 7.87e3 - 9.0, y * 1e6, kp, np.ones_like(t)])
    rec = tmp_path / "export.csv"
    np.savetxt(rec, rows, delimiter=",", header="time_s,K101-DE-X,K101-DE-Y,KP,spare", comments="")
    machine = tmp_path / "k101.toml"
    machine.write_text("""speed_range_rpm = [2400, 3600]
[[points]]
name = "de_x"
tags = ["K101-DE-X"]
kind = "lateral_x"
station = 4
sensitivity_v_per_mm = 7.87
reference_gap_v = -9.0
[[points]]
name = "de_y"
tags = ["K101-DE-Y"]
kind = "lateral_y"
station = 4
unit = "um"
[[points]]
name = "kp"
tags = ["KP"]
kind = "keyphasor"
unit = "V"
""")
    assert main(["diagnose", str(rec), "--model-free", "--machine", str(machine), "--format", "json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert set(doc["harmonics"]) == {"de_x", "de_y"}
    assert doc["harmonics"]["de_x"]["amplitude"][1] == pytest.approx(20e-6, rel=1e-3)
    assert any("'spare'" in w and "not used" in w for w in doc["warnings"])
    machine.write_text('[[points]]\nname = "de_x"\nkind = "lateral_x"\nunit = "V"\n')
    assert main(["diagnose", str(rec), "--model-free", "--machine", str(machine)]) == 2
    assert "needs a sensitivity" in capsys.readouterr().err
