"""Two `couplingdx serve` instances on one PostgreSQL database share a batch; one is killed with SIGKILL
while it holds files; the other takes them back when their leases run out and finishes the batch, every
file diagnosed exactly once (a real PostgreSQL: skipped where none answers)."""

from __future__ import annotations

import os
import signal
import time

import httpx
import pytest

from tests.service.conftest import mcap_bytes, record
from tests.service.test_restart import _free_port, _start

LEASE_S = 4.0
N_FILES = 40


def _jobs(url: str, batch_id: str) -> list[dict]:
    import psycopg
    from psycopg.rows import dict_row

    with psycopg.connect(url, row_factory=dict_row) as conn:
        return conn.execute("SELECT j.id, j.status, j.claimed_by, j.attempts FROM jobs j JOIN batch_files f "
                            "ON f.job_id = j.id WHERE f.batch_id = %s", (batch_id,)).fetchall()


def _files(url: str, batch_id: str) -> list[dict]:
    import psycopg
    from psycopg.rows import dict_row

    with psycopg.connect(url, row_factory=dict_row) as conn:
        return conn.execute("SELECT sha256 FROM batch_files WHERE batch_id = %s", (batch_id,)).fetchall()


def _diagnoses_per_file(url: str, batch_id: str) -> dict[str, int]:
    import psycopg

    with psycopg.connect(url) as conn:
        return dict(conn.execute("SELECT source_sha256, COUNT(*) FROM diagnoses WHERE batch_id = %s "
                                 "GROUP BY source_sha256", (batch_id,)).fetchall())


def _owned_by(job: dict, pid: int) -> bool:
    return (job["claimed_by"] or "").split(":")[1:2] == [str(pid)]


@pytest.mark.slow
def test_two_instances_share_a_batch_and_one_killed_mid_batch_loses_and_duplicates_nothing(tmp_path, postgres_url,
                                                                                         record_property):
    env = {"COUPLINGDX_DATABASE_URL": postgres_url, "COUPLINGDX_JOB_LEASE_S": str(LEASE_S),
           "COUPLINGDX_JOB_WORKERS": "1"}
    data_dir = tmp_path / "shared"  # both see the same blob store, as a fleet's instances see a shared volume
    victim, victim_url = _start(data_dir, _free_port(), **env)  # no data-directory lock in PostgreSQL mode
    survivor = None
    try:
        survivor, survivor_url = _start(data_dir, _free_port(), **env)
        files = [("files", (f"rec{k}.mcap", mcap_bytes(record(seed=k, duration_s=0.5)), "application/octet-stream"))
                 for k in range(N_FILES)]
        batch = httpx.post(f"{victim_url}/v1/batches", files=files, timeout=60).json()
        deadline = time.monotonic() + 120
        held: list[dict] = []
        while time.monotonic() < deadline:  # until both work on the batch and the victim holds a file
            jobs = _jobs(postgres_url, batch["id"])
            held = [j for j in jobs if j["status"] == "running" and _owned_by(j, victim.pid)]
            done_by = {j["claimed_by"] for j in jobs if j["status"] == "done"}
            if held and len(done_by) == 2:
                break
            time.sleep(0.02)
        os.kill(victim.pid, signal.SIGKILL)
        killed_at = time.monotonic()
        victim.wait(timeout=10)
        jobs = _jobs(postgres_url, batch["id"])
        held = [j for j in jobs if j["status"] == "running" and _owned_by(j, victim.pid)]
        done = sum(j["status"] == "done" for j in jobs)
        assert held and 0 < done < N_FILES, f"the kill did not land mid-batch ({done} done, {len(held)} held)"

        state: dict = {}
        while time.monotonic() < killed_at + LEASE_S + 60:  # every file's results in, every job ended
            state = httpx.get(f"{survivor_url}/v1/batches/{batch['id']}", timeout=5).json()
            # (a file the victim finished but did not mark done counts as done in the batch at once; its job
            # ends when the survivor has run it again, after the lease)
            if state["status"] == "done" and all(j["status"] == "done" for j in _jobs(postgres_url, batch["id"])):
                break
            time.sleep(0.1)
        finished_s = time.monotonic() - killed_at
        assert state["status"] == "done", state
        # the target (within the lease + 10 s) is a measured figure (README), not a timed assertion:
        # a loaded CI machine may take longer without anything being wrong
        record_property("finished_after_kill_s", round(finished_s, 2))
        assert state["files_done"] == N_FILES and state["files_failed"] == 0 and state["records"] == N_FILES
        assert len(state["results"]) == N_FILES == len({r["id"] for r in state["results"]})
        per_file = _diagnoses_per_file(postgres_url, batch["id"])
        assert sorted(per_file) == sorted(f["sha256"] for f in _files(postgres_url, batch["id"]))
        assert set(per_file.values()) == {1}  # every file diagnosed, none twice
        listed = httpx.get(f"{survivor_url}/v1/machines/paper/diagnoses", params={"limit": 1000}, timeout=5).json()
        assert listed["count"] == N_FILES
        after = {j["id"]: j for j in _jobs(postgres_url, batch["id"])}
        for job in held:  # what the victim held, the survivor finished, on a second attempt
            assert after[job["id"]]["status"] == "done" and _owned_by(after[job["id"]], survivor.pid)
            assert after[job["id"]]["attempts"] == 2
    finally:
        for proc in (victim, survivor):
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                proc.wait(timeout=30)


def test_two_apps_on_one_database_see_one_state(tmp_path, postgres_url):
    """In-process: what one instance accepts, the other reports (machines, diagnoses, batches, jobs, reports)."""
    from fastapi.testclient import TestClient

    from service.app import create_app
    from tests.service.conftest import make_settings, npz_bytes, wait_ready
    from tests.service.test_app import _wait_batch

    settings = make_settings(tmp_path, database_url=postgres_url, job_workers=1)  # one data directory: no lock
    with TestClient(create_app(settings)) as one, TestClient(create_app(settings)) as two:
        wait_ready(one)
        wait_ready(two)
        dx = one.post("/v1/machines/paper/diagnoses", content=npz_bytes(record())).json()
        assert two.get(f"/v1/diagnoses/{dx['id']}").json()["diagnosis"] == dx["diagnosis"]
        assert two.get(dx["report_url"]).status_code == 200
        files = [("files", (f"r{k}.mcap", mcap_bytes(record(seed=k, duration_s=0.5)), "x")) for k in range(4)]
        batch = _wait_batch(two, one.post("/v1/batches", files=files).json())
        assert batch["files_done"] == 4 and one.get(f"/v1/batches/{batch['id']}").json() == batch
        jobs = {j["id"] for j in one.get("/v1/jobs", params={"lane": "batch"}).json()["data"]}
        assert jobs == {j["id"] for j in two.get("/v1/jobs", params={"lane": "batch"}).json()["data"]}
        assert len(jobs) == 4
        listed = two.get("/v1/machines/paper/diagnoses").json()
        assert listed["count"] == 5
        assert "couplingdx_machine_confidence" in one.get("/metrics").text
