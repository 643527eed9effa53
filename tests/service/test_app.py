"""The REST service with the real app: every route's success and failure paths, auth, limits, reports."""

from __future__ import annotations

import json
import shutil
import subprocess
import time

import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from service.security import create_key, hash_key
from service.storage import DataDirLocked, SqliteRepository, lock_data_dir
from simulator.examples import reference_rig
from tests.service.conftest import make_settings, mcap_bytes, npz_bytes, record, wait_ready


def test_health_ready_metrics(client):
    assert client.get("/healthz").json() == {"status": "ok"}
    ready = client.get("/readyz")
    assert ready.status_code == 200 and ready.json()["library"]["status"] == "ready"
    client.post("/v1/machines/paper/diagnoses", content=npz_bytes(record()))
    text = client.get("/metrics").text
    for name in ("couplingdx_request_seconds_bucket", "couplingdx_diagnoses_total", "couplingdx_job_queue_depth",
                 "couplingdx_ingest_bytes_total"):
        assert name in text
    assert 'condition="combined_misalignment"' in text
    assert client.get("/openapi.json").json()["info"]["title"] == "couplingdx"


def test_machines_crud(client):
    listed = client.get("/v1/machines").json()
    assert listed["count"] == 1 and listed["data"][0]["id"] == "paper"
    r = client.post("/v1/machines", json={"id": "k101", "name": "compressor", "rig": "paper"})
    assert r.status_code == 201 and r.json()["rig_name"] == "paper"
    dup = client.post("/v1/machines", json={"id": "k101", "rig": "paper"})
    assert dup.status_code == 409 and "exists already" in dup.json()["detail"]
    toml = reference_rig().model_copy(update={"name": "pump", "torsional_damping_beta_s": 6e-6}).to_toml_text()
    r = client.post("/v1/machines?id=p7&name=pump", content=toml, headers={"content-type": "application/toml"})
    assert r.status_code == 201 and r.json()["library"]["status"] in ("building", "ready")
    rig = reference_rig().model_dump(mode="json")
    r = client.put("/v1/machines/p7", json={"id": "p7", "name": "pump 7", "rig_config": rig})
    assert r.status_code == 200 and r.json()["name"] == "pump 7"
    assert r.json()["rig_hash"] == reference_rig().config_hash()
    assert client.get("/v1/machines/p7").json()["library"]["status"] == "ready"  # same rig as paper: shared
    assert client.delete("/v1/machines/p7").status_code == 204
    assert client.get("/v1/machines/p7").status_code == 404
    assert client.delete("/v1/machines/p7").status_code == 404


@pytest.mark.parametrize(
    ("body", "match"),
    [
        ({"id": "x"}, "give exactly one of rig"),
        ({"id": "x", "rig": "turbine"}, "not a bundled rig"),
        ({"id": "x", "rig_toml": "name = ["}, "not valid TOML"),
        ({"id": "bad id!", "rig": "paper"}, "id"),
        ({"id": "x", "rig": "paper", "colour": "red"}, "colour"),
    ],
)
def test_bad_machines_are_422_with_a_reason(client, body, match):
    r = client.post("/v1/machines", json=body)
    assert r.status_code == 422 and match in r.json()["detail"]


def test_bad_rig_config_names_the_field(client):
    rig = reference_rig().model_dump(mode="json")
    rig["sections"][0]["length_m"] = -1
    r = client.post("/v1/machines", json={"id": "x", "rig_config": rig})
    assert r.status_code == 422 and "sections.0.length_m" in r.json()["detail"]


@pytest.mark.parametrize("fmt", ["npz", "json", "mcap"])
def test_diagnose_a_record(client, fmt):
    rec = record()
    body = {"npz": npz_bytes, "mcap": mcap_bytes, "json": lambda r: json.dumps(r.to_json_dict()).encode()}[fmt](rec)
    r = client.post("/v1/machines/paper/diagnoses", content=body)
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["diagnosis"]["schema"] == "couplingdx.diagnosis/1"
    assert doc["diagnosis"]["condition"] == "combined_misalignment"
    again = client.get(f"/v1/diagnoses/{doc['id']}").json()
    assert again["diagnosis"]["condition"] == "combined_misalignment"


@pytest.mark.parametrize(
    ("body", "status", "match"),
    [
        (b"", 422, "the request body is empty"),
        (b"garbage", 422, "unrecognised record format"),
        (b'{"sample_rate_hz": 1000, "channels": [{"kind": "torsional", "samples": [1, "x"]}]}', 422,
         "channels[0].samples must be a list of numbers"),
        (b'{"sample_rate_hz": 1000, "channels": [{"kind": "torsional", "samples": [1, 2, 3]}]}', 422,
         "cannot estimate the shaft speed"),
        (b'{"sample_rate_hz": 5e-324, "speed_hz": 5e-324, "channels": [{"kind": "lateral_x", "samples": [0]}]}', 422,
         "within 1 Hz-10 MHz"),  # found by schemathesis: the diagnostics raised a bare ValueError (a 500)
    ],
)
def test_bad_records_are_4xx_never_500(client, body, status, match):
    r = client.post("/v1/machines/paper/diagnoses", content=body)
    assert r.status_code == status and match in r.json()["detail"]


def test_resource_bombs_are_4xx(client):
    deep = b'{"a": ' * 100_000 + b"1" + b"}" * 100_000
    r = client.post("/v1/machines/paper/diagnoses", content=deep)
    assert r.status_code == 422 and "nested too deeply" in r.json()["detail"]
    many = {"sample_rate_hz": 1000.0, "channels": [{"kind": "torsional", "station": 4, "samples": [0.0, 1.0]}] * 300}
    r = client.post("/v1/machines/paper/diagnoses", content=json.dumps(many).encode())
    assert r.status_code == 422 and "over the limit of 256" in r.json()["detail"]


def test_unknown_resources_are_404(client):
    assert client.post("/v1/machines/nope/diagnoses", content=b"x").status_code == 404
    assert client.get("/v1/diagnoses/dx_missing").status_code == 404
    assert client.get("/v1/diagnoses/dx_missing/report").status_code == 404
    assert client.get("/v1/batches/batch_missing").status_code == 404
    assert client.get("/v1/jobs/job_missing").status_code == 404
    assert client.get("/v1/machines/nope/diagnoses").status_code == 404


def test_library_not_ready_is_503_with_retry_after(client):
    toml = reference_rig().model_copy(update={"name": "slow", "torsional_damping_beta_s": 7e-6}).to_toml_text()
    client.post("/v1/machines?id=slow", content=toml, headers={"content-type": "application/toml"})
    r = client.post("/v1/machines/slow/diagnoses", content=npz_bytes(record()))
    if r.status_code == 200:  # the small library may already be built
        return
    assert r.status_code == 503 and r.headers["retry-after"] == "10" and "signature library" in r.json()["detail"]


def test_batch_of_mcap_files_end_to_end(client):
    files = [("files", (f"f{k}.mcap", mcap_bytes(record(seed=k)), "application/octet-stream")) for k in range(3)]
    r = client.post("/v1/batches", files=files)
    assert r.status_code == 202
    batch = r.json()
    assert batch["files_total"] == 3 and batch["status"] in ("queued", "running", "done")
    deadline = time.monotonic() + 60
    while batch["status"] != "done" and time.monotonic() < deadline:
        time.sleep(0.2)
        batch = client.get(f"/v1/batches/{batch['id']}").json()
    assert batch["status"] == "done" and batch["files_done"] == 3 and batch["records"] == 3
    assert len(batch["results"]) == 3 and {x["condition"] for x in batch["results"]} == {"combined_misalignment"}
    listed = client.get("/v1/machines/paper/diagnoses", params={"since": time.time() - 600}).json()
    assert listed["count"] >= 3
    assert client.get("/v1/machines/paper/diagnoses", params={"until": 1.0}).json()["count"] == 0
    job = client.get(f"/v1/jobs/{batch['files'][0]['job_id']}").json()
    assert job["status"] == "done" and job["progress"] == 1.0


def test_batch_errors(client):
    assert client.post("/v1/batches", content=b"x").status_code == 422
    r = client.post("/v1/batches", files=[("other", ("a", b"x"))])
    assert r.status_code == 422 and "unexpected multipart field 'other'" in r.json()["detail"]
    r = client.post("/v1/batches", data={"machine_id": "paper"}, files=[])
    assert r.status_code == 422
    r = client.post("/v1/batches", files=[("files", ("bad.mcap", b"not a recording"))])
    assert r.status_code == 202
    batch = r.json()
    deadline = time.monotonic() + 30
    while batch["status"] != "done" and time.monotonic() < deadline:
        time.sleep(0.2)
        batch = client.get(f"/v1/batches/{batch['id']}").json()
    assert batch["files_failed"] == 1 and "unrecognised record format" in batch["files"][0]["error"]


def test_large_record_becomes_a_job(tmp_path):
    with TestClient(create_app(make_settings(tmp_path, sync_max_bytes=10_000))) as c:
        wait_ready(c)
        r = c.post("/v1/machines/paper/diagnoses", content=npz_bytes(record()))
        assert r.status_code == 202
        url = r.json()["status_url"]
        deadline = time.monotonic() + 30
        while c.get(url).json()["status"] != "done" and time.monotonic() < deadline:
            time.sleep(0.2)
        assert c.get(url).json()["results"][0]["condition"] == "combined_misalignment"


def test_upload_limits_are_413(tmp_path):
    with TestClient(create_app(make_settings(tmp_path, max_upload_bytes=50_000))) as c:
        wait_ready(c)
        r = c.post("/v1/machines/paper/diagnoses", content=b"x" * 60_000)
        assert r.status_code == 413 and "over the limit" in r.json()["detail"]

        def chunks():
            for _ in range(10):
                yield b"y" * 10_000

        r = c.post("/v1/machines/paper/diagnoses", content=chunks())
        assert r.status_code == 413


def test_api_keys_are_required_without_dev_mode(tmp_path):
    settings = make_settings(tmp_path, dev_mode=False)
    with TestClient(create_app(settings)) as c:
        assert c.get("/healthz").status_code == 200
        r = c.get("/v1/machines")
        assert r.status_code == 401 and "API key" in r.json()["detail"]
        assert c.get("/v1/machines", headers={"X-API-Key": "wrong"}).status_code == 403
        key = create_key()
        SqliteRepository(settings.data_dir / "couplingdx.sqlite").add_key("ops", hash_key(key))
        assert c.get("/v1/machines", headers={"X-API-Key": key}).status_code == 200
        assert c.get("/v1/machines", headers={"Authorization": f"Bearer {key}"}).status_code == 200


def test_keys_are_stored_hashed(tmp_path):
    repo = SqliteRepository(tmp_path / "db.sqlite")
    key = create_key()
    repo.add_key("ops", hash_key(key))
    raw = (tmp_path / "db.sqlite").read_bytes() + b"".join(p.read_bytes() for p in tmp_path.glob("db.sqlite-*"))
    assert key.encode() not in raw and repo.key_exists(hash_key(key))


def test_second_service_on_the_same_data_dir_is_refused(tmp_path):
    fd = lock_data_dir(tmp_path)
    with pytest.raises(DataDirLocked, match="in use by another couplingdx service"):
        lock_data_dir(tmp_path)
    import os

    os.close(fd)
    os.close(lock_data_dir(tmp_path))


def test_report_page(client, tmp_path):
    r = client.post("/v1/machines/paper/diagnoses", content=npz_bytes(record()))
    report = client.get(r.json()["report_url"])
    assert report.status_code == 200 and report.headers["content-type"].startswith("text/html")
    page = report.text
    assert "combined misalignment" in page and page.count("<svg") >= 10  # spectra + the engineer's plots
    for ident in ('id="orbit-', 'id="centreline-', 'id="waveform-0"', 'id="trend-offset"', 'id="polar-0"'):
        assert ident in page
    assert "Order spectra" in page and "Evidence" in page and "zone-" in page and "Trend" in page


@pytest.mark.slow
def test_report_renders_in_headless_chromium(client, tmp_path):
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("Debian's chromium is not installed (.ci/run installs it)")
    r = client.post("/v1/machines/paper/diagnoses", content=npz_bytes(record()))
    page = tmp_path / "report.html"
    page.write_text(client.get(r.json()["report_url"]).text)
    shot = tmp_path / "report.png"
    subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                    "--disable-background-networking", "--disable-component-update", "--disable-sync",
                    f"--user-data-dir={tmp_path / 'profile'}", "--window-size=1200,9000",
                    f"--screenshot={shot}", page.as_uri()], check=True, capture_output=True, timeout=120)
    import matplotlib.image

    pixels = matplotlib.image.imread(shot)
    assert pixels.shape[:2] == (9000, 1200)  # the whole page: the engineer's plots, then the spectra
    colours = pixels[..., :3].reshape(-1, 3)
    blue = ((colours[:, 2] > 0.6) & (colours[:, 0] < 0.3)).mean()  # the measured bars are drawn
    orange = ((colours[:, 0] > 0.9) & (colours[:, 1] > 0.4) & (colours[:, 1] < 0.6) & (colours[:, 2] < 0.2)).mean()
    assert blue > 1e-4 and orange > 1e-5, (blue, orange)
    assert (colours.std(axis=0) > 0.05).all()  # not a blank page


def _diagnose_both_ways(c) -> tuple[dict, list[dict]]:
    """A record diagnosed at once and a batch file, as the service stores them (ids and times dropped)."""
    r = c.post("/v1/machines/paper/diagnoses", content=npz_bytes(record()))
    assert r.status_code == 200, r.text
    batch = c.post("/v1/batches", files=[("files", (f"{k}.mcap", mcap_bytes(record(seed=k)), "x"))
                                         for k in (3, 4)]).json()
    batch = _wait_batch(c, batch)
    assert batch["files_done"] == 2, batch
    docs = [c.get(f"/v1/diagnoses/{row['id']}").json() for row in batch["results"]]
    return _comparable(r.json()["diagnosis"]), [_comparable(d) for d in docs]


def _comparable(doc):
    """A stored diagnosis without what differs between any two runs: ids, times, links, wall-clock seconds."""
    if isinstance(doc, dict):
        return {k: _comparable(v) for k, v in doc.items() if k not in ("id", "created", "report_url", "wall_s")}
    return [_comparable(v) for v in doc] if isinstance(doc, list) else doc


@pytest.mark.slow
def test_diagnoses_and_batches_on_a_dask_cluster_equal_the_local_pools(tmp_path):
    distributed = pytest.importorskip("distributed")
    with TestClient(create_app(make_settings(tmp_path / "local"))) as c:
        wait_ready(c)
        local = _diagnose_both_ways(c)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:  # worker processes, as a fleet's are
        settings = make_settings(tmp_path / "dask", dask_address=cluster.scheduler_address)
        with TestClient(create_app(settings)) as c:
            wait_ready(c)
            on_dask = _diagnose_both_ways(c)
            ran = cluster.get_client().run(lambda dask_worker: dask_worker.state.executed_count)
    assert local[0]["condition"] == "combined_misalignment"
    assert on_dask == local  # the same documents, to the last digit
    assert sum(ran.values()) > 0  # the work did go to the cluster's workers


def _wait_batch(client, batch, timeout=60.0):
    deadline = time.monotonic() + timeout
    while batch["status"] != "done" and time.monotonic() < deadline:
        time.sleep(0.1)
        batch = client.get(f"/v1/batches/{batch['id']}").json()
    return batch


def test_a_dead_diagnosis_worker_is_replaced_and_the_batch_still_runs(client):
    import os
    from concurrent.futures.process import BrokenProcessPool

    engine = client.app.state.engine
    broken = engine.executor
    with pytest.raises(BrokenProcessPool):
        broken.submit(os._exit, 3).result(timeout=60)  # a worker killed, as the OOM killer would
    batch = client.post("/v1/batches", files=[("files", ("a.mcap", mcap_bytes(record(seed=5)), "x"))]).json()
    batch = _wait_batch(client, batch)
    assert batch["files_done"] == 1 and batch["results"][0]["condition"] == "combined_misalignment"
    assert engine.executor is not broken
    again = engine.executor
    with pytest.raises(BrokenProcessPool):
        again.submit(os._exit, 3).result(timeout=60)
    r = client.post("/v1/machines/paper/diagnoses", content=npz_bytes(record(seed=8)))
    assert r.status_code == 200 and engine.executor is not again


def test_batch_records_of_unregistered_machines_fail_alone(client):
    data = mcap_bytes(record(seed=6), record(machine="ghost", seed=7))
    batch = _wait_batch(client, client.post("/v1/batches", files=[("files", ("two.mcap", data, "x"))]).json())
    (f,) = batch["files"]
    assert f["status"] == "partial" and f["n_records"] == 2 and "'ghost', which is not registered" in f["error"]
    assert [r["machine_id"] for r in batch["results"]] == ["paper"]


def test_files_in_flight_when_a_worker_dies_are_run_again_alone_not_failed(client):
    import os

    engine = client.app.state.engine
    pool = engine.executor
    files = [("files", (f"f{k}.mcap", mcap_bytes(record(seed=20 + k, duration_s=6.0)), "x")) for k in range(6)]
    batch = client.post("/v1/batches", files=files).json()
    deadline = time.monotonic() + 60
    while batch["files_done"] == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
        batch = client.get(f"/v1/batches/{batch['id']}").json()
    assert 0 < batch["files_done"] < 6, "the kill must land mid-batch"
    pool.submit(os._exit, 3)  # a worker dies (as to the OOM killer) while others diagnose innocent files
    batch = _wait_batch(client, batch, timeout=120)
    assert batch["status"] == "done" and batch["files_done"] == 6 and batch["files_failed"] == 0
    assert engine.executor is not pool


def test_a_call_that_kills_its_worker_alone_is_the_one_blamed(client):
    import os
    from concurrent.futures.process import BrokenProcessPool

    engine = client.app.state.engine
    pool = engine.executor
    with pytest.raises(BrokenProcessPool):
        engine._run_solo(os._exit, 3)
    assert engine.executor is pool and pool.submit(int).result(timeout=60) == 0  # the shared pool is untouched


def test_an_unusable_library_is_rebuilt_and_a_failed_one_fails_only_its_records(client):
    engine = client.app.state.engine
    gone = reference_rig().model_copy(update={"name": "gone", "torsional_damping_beta_s": 6.2e-6})
    engine.repo.upsert_machine("broken", "library file gone", gone.to_toml_text(), gone.config_hash())
    engine.repo.set_library(gone.config_hash(), status="ready", path=str(engine.settings.data_dir / "missing.cdxlib"))
    boom = reference_rig().model_copy(update={"name": "boom", "torsional_damping_beta_s": 6.3e-6})
    engine.repo.upsert_machine("failed", "library build failed", boom.to_toml_text(), boom.config_hash())
    engine.repo.set_library(boom.config_hash(), status="failed", error="boom")
    data = mcap_bytes(record(seed=30), record(machine="broken", seed=31), record(machine="failed", seed=32))
    batch = _wait_batch(client, client.post("/v1/batches", files=[("files", ("three.mcap", data, "x"))]).json(),
                        timeout=180)
    (f,) = batch["files"]
    assert f["status"] == "partial" and sorted(r["machine_id"] for r in batch["results"]) == ["broken", "paper"]
    assert "'failed' failed to build: boom" in f["error"]
    assert client.get("/v1/machines/broken/library").json()["status"] == "ready"
    r = client.post("/v1/machines/failed/diagnoses", content=npz_bytes(record(machine="failed")))
    assert r.status_code == 409 and "failed to build: boom" in r.json()["detail"] and "/retry" in r.json()["detail"]
