"""Machines own their measurement points (JSON and TOML), records name only points, and the plots are served."""

from __future__ import annotations

import io
import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from tests.service.conftest import record


@pytest.fixture
def client(shared_client):
    return shared_client


def _points(rec, *, volts=False):
    points = []
    for c in rec.channels:
        doc = {"name": c.name, "tags": [f"K101-{c.name.upper()}"], "kind": c.kind, "station": c.station}
        if c.probe_angle_rad is not None:
            doc["probe_angle_deg"] = math.degrees(c.probe_angle_rad)
        if c.kind.startswith("lateral"):
            doc.update({"sensitivity_v_per_mm": 7.87, "reference_gap_v": -9.0} if volts else {"unit": "um"})
        else:
            doc["unit"] = "V" if c.kind == "keyphasor" else "rad"
        points.append(doc)
    return points


def _plain_csv(rec, *, volts=False, extra=True):
    t = np.arange(rec.n_samples) / rec.sample_rate_hz
    cols, names = [t], ["time_s"]
    for c in rec.channels:
        names.append(f"K101-{c.name.upper()}")
        if c.kind.startswith("lateral"):
            cols.append(c.samples * 7.87e3 - 9.0 if volts else c.samples * 1e6)
        else:
            cols.append(c.samples)
    if extra:
        names.append("ch17")
        cols.append(np.zeros_like(t))
    buf = io.StringIO()
    np.savetxt(buf, np.column_stack(cols), delimiter=",", header=",".join(names), comments="", fmt="%.12g")
    return buf.getvalue().encode()


def _svg_ok(text):
    root = ET.fromstring(text)
    assert root.tag.endswith("svg")
    return root


def test_a_machine_registers_its_points_and_a_plain_export_is_diagnosed_by_them(client):
    rec = record(seed=11)
    body = {"id": "k101", "rig": "paper", "metadata": {"rotation": "x_to_y", "bearing_clearances_um": {"4": 150},
                                                        "points": _points(rec, volts=True)}}
    made = client.post("/v1/machines", json=body)
    assert made.status_code == 201, made.text
    assert [p["name"] for p in made.json()["metadata"]["points"]] == [c.name for c in rec.channels]
    answer = client.post("/v1/machines/k101/diagnoses", content=_plain_csv(rec, volts=True),
                         headers={"content-type": "text/csv"})
    assert answer.status_code == 200, answer.text
    doc = answer.json()["diagnosis"]
    assert set(doc["harmonics"]) == {c.name for c in rec.channels if c.kind != "keyphasor"}
    assert any("'ch17'" in w and "not used" in w for w in doc["warnings"])
    assert "_plots" not in doc
    plain = client.post("/v1/machines/paper/diagnoses", content=_plain_csv(rec, extra=False))
    assert plain.status_code == 422 and "measurement point" in plain.json()["detail"]  # paper has no points

    diagnosis_id = answer.json()["id"]
    orbit = client.get(f"/v1/diagnoses/{diagnosis_id}/plots/orbit").json()
    assert orbit["pairs"] and orbit["pairs"][0]["whirl"] in ("forward", "reverse")
    centre = client.get(f"/v1/diagnoses/{diagnosis_id}/plots/centreline").json()
    station4 = next(p for p in centre["pairs"] if p["station"] == 4)
    assert station4["referenced"] and station4["clearance_m"] == pytest.approx(150e-6)
    wave = client.get(f"/v1/diagnoses/{diagnosis_id}/plots/waveform").json()
    assert len(wave["channels"]) == len(rec.channels)
    for plot in ("orbit", "centreline", "waveform"):
        svg = client.get(f"/v1/diagnoses/{diagnosis_id}/plots/{plot}", params={"format": "svg"})
        assert svg.headers["content-type"].startswith("image/svg+xml")
        _svg_ok(svg.text)
    assert client.get(f"/v1/diagnoses/{diagnosis_id}/plots/spectrum").status_code == 422
    assert client.get("/v1/diagnoses/dx_nope/plots/orbit").status_code == 404

    page = client.get(answer.json()["report_url"]).text
    for ident in ("orbit-4", "centreline-4", "waveform-0", "trend-offset", "bode-amp-0", "polar-0"):
        assert f'id="{ident}"' in page


def test_toml_bodies_carry_the_points_and_bad_points_are_422_with_the_reason(client):
    rec = record(seed=12)
    rig_toml = client.get("/v1/machines/paper").json()["rig_toml"]
    lines = [rig_toml, "[machine]", 'rotation = "y_to_x"']
    for p in _points(rec)[:2]:
        lines.append("[[machine.points]]")
        lines += [f"{k} = {v!r}".replace("'", '"') for k, v in p.items()]
    made = client.post("/v1/machines", params={"id": "k102"}, content="\n".join(lines),
                       headers={"content-type": "application/toml"})
    assert made.status_code == 201, made.text
    meta = made.json()["metadata"]
    assert meta["rotation"] == "y_to_x" and len(meta["points"]) == 2
    assert made.json()["rig_hash"] == client.get("/v1/machines/paper").json()["rig_hash"]
    bad = client.put("/v1/machines/k102/metadata", json={"points": [{"name": "a", "kind": "lateral_x", "unit": "V"}]})
    assert bad.status_code == 422 and "needs a sensitivity" in bad.json()["detail"]
    bad = client.post("/v1/machines", json={"id": "k103", "rig": "paper", "metadata": {"points": [{"kind": "x"}]}})
    assert bad.status_code == 422 and "needs a name and a kind" in bad.json()["detail"]
    assert client.get("/v1/machines/k103").status_code == 404  # nothing registered on a bad body
    toml = '[[points]]\nname = "de_x"\nkind = "lateral_x"\nstation = 4\nunit = "mil"\n'
    put = client.put("/v1/machines/k102/metadata", content=toml, headers={"content-type": "application/toml"})
    assert put.status_code == 200 and put.json()["points"][0]["unit"] == "mil"
    assert client.get("/v1/machines/k102/metadata").json() == put.json()


def test_machine_history_plots_need_no_reanalysis(client, monkeypatch):
    rec = record(seed=13)
    client.post("/v1/machines", json={"id": "k104", "rig": "paper", "metadata": {"points": _points(rec)}})
    ids = []
    for seed in (21, 22, 23):
        r = client.post("/v1/machines/k104/diagnoses", content=_plain_csv(record(seed=seed), extra=False))
        assert r.status_code == 200, r.text
        ids.append(r.json()["id"])
    engine = client.app.state.engine

    def no_analysis(*args):
        raise AssertionError("a history plot analysed a record again")

    monkeypatch.setattr(engine, "run_in_pool", no_analysis)
    trend = client.get("/v1/machines/k104/plots/trend").json()
    assert trend["ids"] == ids and len(trend["offset_m"]["low"]) == 3
    assert set(trend["iso_boundaries_m"]) == {"A/B", "B/C", "C/D"}
    bode = client.get("/v1/machines/k104/plots/bode").json()
    lateral = [n for n, c in bode["channels"].items() if c["kind"].startswith("lateral")]
    assert lateral and all(len(bode["channels"][n]["1X"]["amplitude"]) == 3 for n in lateral)
    assert all(s == pytest.approx(50.0, rel=1e-3) for s in bode["channels"][lateral[0]]["speed_hz"])
    later = client.get("/v1/machines/k104/plots/polar", params={"since": trend["created"][1]}).json()
    assert later["ids"] == ids[1:]
    for plot in ("trend", "bode", "polar"):
        _svg_ok(client.get(f"/v1/machines/k104/plots/{plot}", params={"format": "svg"}).text)
    assert client.get("/v1/machines/nope/plots/trend").status_code == 404


def test_a_batch_for_a_machine_reads_its_files_by_the_points_and_keeps_their_plots(client):
    import time

    rec = record(seed=14)
    client.post("/v1/machines", json={"id": "k105", "rig": "paper", "metadata": {"points": _points(rec, volts=True)}})
    files = [("files", (f"export{k}.csv", _plain_csv(record(seed=30 + k), volts=True), "text/csv")) for k in range(2)]
    batch = client.post("/v1/batches", files=files, data={"machine_id": "k105"}).json()
    deadline = time.monotonic() + 120
    while batch["status"] not in ("done", "failed", "partial") and time.monotonic() < deadline:
        time.sleep(0.2)
        batch = client.get(f"/v1/batches/{batch['id']}").json()
    assert batch["status"] == "done", batch
    assert any("'ch17'" in w for f in batch["files"] for w in f["warnings"])
    for result in batch["results"]:
        orbit = client.get(f"/v1/diagnoses/{result['id']}/plots/orbit").json()
        assert orbit["pairs"] and "_plots" not in client.get(f"/v1/diagnoses/{result['id']}").json()["diagnosis"]
    assert set(client.get("/v1/machines/k105/plots/trend").json()["ids"]) == {r["id"] for r in batch["results"]}


def _chromium():
    import shutil

    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("Debian's chromium is not installed (.ci/run installs it)")
    return chromium


def _browse(chromium, path, tmp_path, *args):
    import subprocess

    return subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                           "--disable-background-networking", "--disable-component-update", "--disable-sync",
                           f"--user-data-dir={tmp_path / 'profile'}", *args, path.as_uri()],
                          check=True, capture_output=True, text=True, timeout=120).stdout


@pytest.mark.slow
def test_every_plot_renders_in_headless_chromium(client, tmp_path):
    """Each plot's SVG, as served, is parsed by the browser (no XML error page) and draws its lines."""
    import matplotlib.image

    chromium = _chromium()
    rec = record(seed=15)
    client.post("/v1/machines", json={"id": "k106", "rig": "paper", "metadata": {
        "bearing_clearances_um": {"4": 150}, "points": _points(rec, volts=True)}})
    ids = [client.post("/v1/machines/k106/diagnoses", content=_plain_csv(record(seed=40 + k), volts=True)).json()["id"]
           for k in range(3)]
    urls = {p: f"/v1/diagnoses/{ids[-1]}/plots/{p}" for p in ("orbit", "centreline", "waveform")}
    urls |= {p: f"/v1/machines/k106/plots/{p}" for p in ("trend", "bode", "polar")}
    for plot, url in urls.items():
        path = tmp_path / f"{plot}.svg"
        path.write_text(client.get(url, params={"format": "svg"}).text)
        dom = _browse(chromium, path, tmp_path, "--dump-dom")
        assert "<svg" in dom and "parsererror" not in dom and "error on line" not in dom, plot
        shot = tmp_path / f"{plot}.png"
        _browse(chromium, path, tmp_path, "--window-size=1100,900", f"--screenshot={shot}")
        colours = matplotlib.image.imread(shot)[..., :3].reshape(-1, 3)
        drawn = ((colours[:, 2] > 0.6) & (colours[:, 0] < 0.3)).mean() + \
            ((colours[:, 0] > 0.7) & (colours[:, 1] < 0.3) & (colours[:, 2] < 0.3)).mean()  # blue or red lines
        assert drawn > 1e-4 and (colours.std(axis=0) > 0.02).all(), (plot, drawn)


def test_gap_volts_and_micrometres_diagnose_alike_through_the_model(client):
    """The same record as gap volts (7.87 V/mm, reference -9 V) and as micrometres (the same readings and
    reference): the library's model tier gives the same verdict and sizes."""
    rec = record(seed=16)
    gap_um = -9.0 / 7.87e3 * 1e6
    metres_points = [{**p, "unit": "um", "reference_gap_um": gap_um} if p["kind"].startswith("lateral") else p
                     for p in _points(rec)]
    client.post("/v1/machines", json={"id": "k107", "rig": "paper", "metadata": {"points": _points(rec, volts=True)}})
    client.post("/v1/machines", json={"id": "k108", "rig": "paper", "metadata": {"points": metres_points}})
    t = np.arange(rec.n_samples) / rec.sample_rate_hz
    cols = [t] + [c.samples * 1e6 + gap_um if c.kind.startswith("lateral") else c.samples for c in rec.channels]
    buf = io.StringIO()
    np.savetxt(buf, np.column_stack(cols), delimiter=",", comments="", fmt="%.15g",
               header="time_s," + ",".join(f"K101-{c.name.upper()}" for c in rec.channels))
    volts = client.post("/v1/machines/k107/diagnoses", content=_plain_csv(rec, volts=True)).json()["diagnosis"]
    um = client.post("/v1/machines/k108/diagnoses", content=buf.getvalue().encode()).json()["diagnosis"]
    assert volts["method"] == um["method"] == "model" and volts["condition"] == um["condition"]
    for key in ("offset_m", "angle_rad"):
        assert volts[key]["estimate"] == pytest.approx(um[key]["estimate"], rel=1e-6, abs=1e-12)
    assert volts["fit"]["static_gaps"] == um["fit"]["static_gaps"]
