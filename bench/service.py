"""Benchmark: the service on loopback: diagnosis rate and latency, batch ingest, /healthz during a 1 GB
upload, a library build queued behind batch files, report pages, fail-fast start, first start.

Run: ``python bench/service.py``. It starts ``couplingdx serve --dev`` in a subprocess on a temporary data
directory and library cache (library grid: 2400-3600 rpm, the basis table every 10 rpm), then:
- sends a typical record (8 lateral channels and a keyphasor, 2 s at 8 kHz, NPZ body) from 1, 8 and 32
  concurrent clients (threads with their own connection) and prints requests/s, p50 and p99 latency;
- posts a batch of MCAP files (6 channels and a keyphasor at 10 kHz) and times it until every file is
  diagnosed, beside the in-process `read_mcap` speed over the same bytes (the ratio is the figure);
- streams a 1 GB batch upload while another client asks /healthz every 10 ms: p50/p99/max of /healthz;
- queues 10 batch files of 60 s recordings, then registers a machine with a new rig: how long its library
  build waited to start, in job slots (the median time one batch file takes);
- renders a report once and fetches it 20 times (p50 of the stored page);
- starts a second service on the same data directory and one on a port in use: time to exit code 3.
``--instances N`` (issue 15) runs N instances on one PostgreSQL database (``--database-url``, default a fresh
schema on the test server 127.0.0.1:5432/test, dropped afterwards) sharing one data directory; the load's
clients are spread round-robin over the instances and the batch is posted to the first, diagnosed by all.
Compare ``--instances 1`` with ``--instances 2`` (both on PostgreSQL) on the same cores.
``--first-start`` instead measures the README's first start: the default paper library (1386 points) built
from an empty cache, to /readyz 200, with the service's progress lines.
Targets (issues 6, 13): p99 <= 200 ms and >= 50 diagnoses/s at 8 clients on 2 cores, ingest within 2x of
the reader; /healthz p99 <= 20 ms during the 1 GB upload; the library build starts within one job slot;
a stored report in <= 300 ms p50; a failed start in < 2 s.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from diagnostics.mcap import read_mcap, write_mcap  # noqa: E402
from diagnostics.records import write_record  # noqa: E402
from simulator.config import Misalignment, OperatingPoint  # noqa: E402
from simulator.examples import reference_rig  # noqa: E402
from simulator.sensors import NoiseSpec, SensorLayout, synthesize_record  # noqa: E402


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _record(layout: SensorLayout, seconds: float, fs: float, seed: int):
    op = OperatingPoint(speed_hz=50.0, misalignment=Misalignment(offset_m=2e-4, angle_rad=4.4e-3))
    rec, _ = synthesize_record(reference_rig(), op, layout, sample_rate_hz=fs, duration_s=seconds,
                               noise=NoiseSpec(0.2e-6, 1e-6), rng=np.random.default_rng(seed), machine_id="paper")
    return rec


def _load(bases: list[str], body: bytes, clients: int, requests: int) -> tuple[float, list[float], int]:
    latencies: list[float] = []
    errors = [0]
    lock = threading.Lock()
    per_client = max(1, requests // clients)

    def worker(base: str) -> None:
        with httpx.Client(base_url=base, timeout=120) as c:
            for _ in range(per_client):
                t0 = time.perf_counter()
                r = c.post("/v1/machines/paper/diagnoses", content=body)
                dt = time.perf_counter() - t0
                with lock:
                    latencies.append(dt)
                    errors[0] += r.status_code != 200

    threads = [threading.Thread(target=worker, args=(bases[k % len(bases)],)) for k in range(clients)]
    started = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return time.perf_counter() - started, latencies, errors[0]


def _pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def _serve(port: int, data_dir: Path, env: dict[str, str], http: str, log) -> subprocess.Popen:
    command = [sys.executable, "-m", "service.cli", "serve", "--port", str(port), "--data-dir", str(data_dir),
               "--dev", "--http", http]
    return subprocess.Popen(command, env=env, stdout=log, stderr=log)


def _wait_ready(base: str, limit_s: float) -> float:
    started = time.perf_counter()
    while True:
        try:
            if httpx.get(f"{base}/readyz", timeout=2).status_code == 200:
                return time.perf_counter() - started
        except httpx.HTTPError:
            pass
        if time.perf_counter() - started > limit_s:
            raise SystemExit("the service did not become ready")
        time.sleep(0.2)


def _wait_batch(base: str, batch_id: str, limit_s: float = 600.0) -> dict:
    deadline = time.perf_counter() + limit_s
    while (state := httpx.get(f"{base}/v1/batches/{batch_id}", timeout=30).json())["status"] != "done":
        if time.perf_counter() > deadline:
            raise SystemExit(f"batch {batch_id} did not finish")
        time.sleep(0.02)
    return state


_UPLOADER = """
import sys, time, httpx, numpy as np
base, n_blocks = sys.argv[1], int(sys.argv[2])
boundary = "benchboundary"
head = (f"--{boundary}\\r\\nContent-Disposition: form-data; name=\\"files\\"; filename=\\"big.bin\\"\\r\\n"
        "Content-Type: application/octet-stream\\r\\n\\r\\n").encode()
block = np.random.default_rng(0).bytes(1 << 20)
def body():
    yield head
    for _ in range(n_blocks):
        yield block
    yield f"\\r\\n--{boundary}--\\r\\n".encode()
t0 = time.perf_counter()
r = httpx.post(f"{base}/v1/batches", content=body(), timeout=600,
               headers={"content-type": f"multipart/form-data; boundary={boundary}"})
print(r.status_code, time.perf_counter() - t0, r.json().get("id", ""))
"""


def _healthz_during_upload(base: str, gigabytes: float) -> None:
    """/healthz latency, asked every 10 ms, while another process streams a ``gigabytes`` GB multipart upload
    (the uploader is a process of its own, so the probe does not share its interpreter lock)."""
    n_blocks = int(gigabytes * 1e9) // (1 << 20)
    baseline: list[float] = []
    with httpx.Client(base_url=base, timeout=30) as c:
        for _ in range(300):
            t0 = time.perf_counter()
            c.get("/healthz")
            baseline.append(time.perf_counter() - t0)
            time.sleep(0.01)
    print(f"/healthz alone (no upload, same machine load): p50 {1e3 * statistics.median(baseline):.1f} ms, "
          f"p99 {1e3 * _pct(baseline, 0.99):.1f} ms")
    uploader = subprocess.Popen([sys.executable, "-c", _UPLOADER, base, str(n_blocks)], stdout=subprocess.PIPE,
                                text=True)
    latencies: list[float] = []
    with httpx.Client(base_url=base, timeout=30) as c:
        while uploader.poll() is None:
            t0 = time.perf_counter()
            c.get("/healthz")
            latencies.append(time.perf_counter() - t0)
            time.sleep(0.01)
    status, upload_s, batch_id = uploader.stdout.read().split()  # type: ignore[union-attr]
    size = n_blocks * (1 << 20) / 1e9
    upload_s = float(upload_s)
    print(f"/healthz during a {size:.2f} GB upload ({upload_s:.1f} s, {size * 1e3 / upload_s:.0f} MB/s, "
          f"status {status}): {len(latencies)} probes, p50 {1e3 * statistics.median(latencies):.1f} ms, "
          f"p99 {1e3 * _pct(latencies, 0.99):.1f} ms, max {1e3 * max(latencies):.1f} ms")
    if status == "202":
        _wait_batch(base, batch_id)


def _library_behind_batch_files(base: str, files: int) -> None:
    """Queue ``files`` batch files, then a library build (a new rig): how long the build waited to start."""
    rig = reference_rig()
    layout = SensorLayout(probes=SensorLayout.full(rig).probes[2:4], torsional=(4, 5), keyphasor=True)
    parts = []
    for k in range(files):
        buf = io.BytesIO()
        write_mcap([_record(layout, 60.0, 10_000.0, 100 + k)], buf, derived=False)
        parts.append(("files", (f"slow{k}.mcap", buf.getvalue(), "application/octet-stream")))
    batch = httpx.post(f"{base}/v1/batches", files=parts, timeout=300).json()
    other = rig.model_copy(update={"name": "bench-rig", "torsional_damping_beta_s": 6.05e-6})
    machine = httpx.post(f"{base}/v1/machines", json={"id": "bench-k1", "rig_toml": other.to_toml_text()},
                         timeout=60).json()
    job_id = machine["library"]["job_id"]
    while (job := httpx.get(f"{base}/v1/jobs/{job_id}", timeout=30).json())["started"] is None:
        time.sleep(0.01)
    waiting_behind = sum(f["status"] == "queued" for f in httpx.get(f"{base}/v1/batches/{batch['id']}",
                                                                     timeout=30).json()["files"])
    _wait_batch(base, batch["id"])
    durations = []
    for f in httpx.get(f"{base}/v1/batches/{batch['id']}", timeout=30).json()["files"]:
        j = httpx.get(f"{base}/v1/jobs/{f['job_id']}", timeout=30).json()
        durations.append(j["finished"] - j["started"])
    slot = statistics.median(durations)
    waited = job["started"] - job["created"]
    print(f"library build queued behind {files} batch files ({waiting_behind} still queued when it started): "
          f"started after {1e3 * waited:.0f} ms = {waited / slot:.2f} job slots (a batch file takes "
          f"{1e3 * slot:.0f} ms, median)")


def _reports(base: str, body: bytes) -> None:
    doc = httpx.post(f"{base}/v1/machines/paper/diagnoses", content=body, timeout=60).json()
    t0 = time.perf_counter()
    httpx.get(f"{base}{doc['report_url']}", timeout=300).raise_for_status()
    first = time.perf_counter() - t0
    times = []
    with httpx.Client(base_url=base, timeout=60) as c:
        for _ in range(20):
            t0 = time.perf_counter()
            page = c.get(doc["report_url"])
            times.append(time.perf_counter() - t0)
    print(f"report: first (rendered) {first:.2f} s; stored, 20 fetches: p50 {1e3 * statistics.median(times):.1f} ms,"
          f" max {1e3 * max(times):.1f} ms ({len(page.content) / 1e3:.0f} kB)")


def _fail_fast(data_dir: Path, busy_port: int, env: dict[str, str], tmp: Path) -> None:
    for what, args in (("second service on the data directory", (data_dir, _port())),
                       ("port in use", (tmp / "other-data", busy_port))):
        times, codes = [], set()
        for _ in range(3):
            t0 = time.perf_counter()
            result = subprocess.run([sys.executable, "-m", "service.cli", "serve", "--port", str(args[1]),
                                     "--data-dir", str(args[0]), "--dev"], env=env, capture_output=True, timeout=60)
            times.append(time.perf_counter() - t0)
            codes.add(result.returncode)
        print(f"fail-fast, {what}: exit codes {sorted(codes)}, {statistics.median(times):.2f} s median of 3 "
              f"(whole process, Python start-up included)")


def _first_start(args: argparse.Namespace) -> None:
    port = _port()
    base = f"http://127.0.0.1:{port}"
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "COUPLINGDX_CACHE_DIR": str(Path(tmp) / "cache"), "COUPLINGDX_LOG_JSON": "true"}
        log_path = Path(tmp) / "service.log"
        with log_path.open("w") as log:
            proc = _serve(port, Path(tmp) / "data", env, args.http, log)
            try:
                seconds = _wait_ready(base, 3600)
            finally:
                proc.send_signal(signal.SIGTERM)
                proc.wait(timeout=120)
        lines = [json.loads(line) for line in log_path.read_text().splitlines() if line.startswith("{")]
        for doc in lines:
            if doc["msg"].startswith("library build"):
                print(f"  log: {doc['msg']}: " + ", ".join(f"{k}={doc[k]}" for k in
                                                            ("done", "total", "percent", "points_per_s",
                                                             "remaining_s", "seconds") if k in doc))
        print(f"first start (default paper library, 1386 points, empty cache): /readyz 200 after {seconds:.0f} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--requests", type=int, default=160, help="requests per concurrency level")
    parser.add_argument("--batch-files", type=int, default=10)
    parser.add_argument("--batch-seconds", type=float, default=30.0, help="length of each batch recording")
    parser.add_argument("--upload-gb", type=float, default=1.0, help="size of the upload /healthz is probed during")
    parser.add_argument("--only", nargs="*", default=["load", "batch", "upload", "queue", "report", "failfast"],
                        help="sections to run (default all): load batch upload queue report failfast")
    parser.add_argument("--first-start", action="store_true", help="measure the first start instead (minutes)")
    parser.add_argument("--http", default="auto", help="uvicorn's HTTP implementation (auto, h11, httptools)")
    parser.add_argument("--instances", type=int, default=0,
                        help="N instances on one PostgreSQL database (0: one instance on SQLite, the default)")
    parser.add_argument("--database-url", default=None, help="PostgreSQL for --instances (default: a fresh schema "
                        "on postgresql://postgres@127.0.0.1:5432/test)")
    parser.add_argument("--cache-dir", default=None, help="library cache to reuse between runs (default: a fresh one)")
    args = parser.parse_args()
    if args.first_start:
        _first_start(args)
        return
    ports = [_port() for _ in range(max(1, args.instances))]
    bases = [f"http://127.0.0.1:{port}" for port in ports]
    port, base = ports[0], bases[0]
    with tempfile.TemporaryDirectory() as tmp, _database(args) as database_url:
        env = {**os.environ, "COUPLINGDX_LIBRARY_OFFSET_MM": "0", "COUPLINGDX_LIBRARY_ANGLE_MRAD": "0",
               "COUPLINGDX_LIBRARY_UNBALANCE_KGM": "0", "COUPLINGDX_LOG_JSON": "true",
               "COUPLINGDX_CACHE_DIR": args.cache_dir or str(Path(tmp) / "cache")}
        if database_url:
            env["COUPLINGDX_DATABASE_URL"] = database_url
            args.only = [section for section in args.only if section != "failfast"]  # no data-dir lock to refuse
        log = open(os.environ["BENCH_SERVICE_LOG"], "w") if os.environ.get("BENCH_SERVICE_LOG") else subprocess.DEVNULL  # noqa: SIM115
        procs = [_serve(port, Path(tmp) / "data", env, args.http, log)]
        try:
            print(f"service ready with its library in {_wait_ready(base, 600):.1f} s")
            for other_port, other_base in zip(ports[1:], bases[1:], strict=True):  # the library is built: adopted
                procs.append(_serve(other_port, Path(tmp) / "data", env, args.http, log))
                print(f"another instance ready in {_wait_ready(other_base, 600):.1f} s")
            if database_url:
                print(f"{len(procs)} instance(s) on PostgreSQL, one data directory, {os.cpu_count()} cores, load "
                      f"average {os.getloadavg()[0]:.1f}")
            rig = reference_rig()
            rec = _record(SensorLayout.lateral_only(rig), 2.0, 8000.0, 1)
            path = Path(tmp) / "rec.npz"
            write_record(rec, path)
            body = path.read_bytes()
            if "load" in args.only:
                print(f"typical record: {sum(c.kind != 'keyphasor' for c in rec.channels)} channels + keyphasor x "
                      f"{rec.n_samples} samples (NPZ, {len(body) / 1e6:.2f} MB)")
                _load(bases, body, 2, 8)  # warm-up
                for clients in (1, 8, 32):
                    wall, lat, errors = _load(bases, body, clients, args.requests)
                    print(f"{clients:>2} clients: {len(lat) / wall:.1f} diagnoses/s, p50 "
                          f"{1e3 * statistics.median(lat):.0f} ms, p99 {1e3 * _pct(lat, 0.99):.0f} ms, errors {errors}")
            if "batch" in args.only:
                layout = SensorLayout(probes=SensorLayout.full(rig).probes[2:4], torsional=(4, 5), keyphasor=True)
                files = []
                for k in range(args.batch_files):
                    buf = io.BytesIO()
                    write_mcap([_record(layout, args.batch_seconds, 10_000.0, 10 + k)], buf, derived=False)
                    files.append(buf.getvalue())
                total_mb = sum(len(f) for f in files) / 1e6
                t0 = time.perf_counter()
                for f in files:
                    read_mcap(f)
                reader_s = time.perf_counter() - t0
                t0 = time.perf_counter()
                batch = httpx.post(f"{base}/v1/batches", timeout=300,
                                   files=[("files", (f"f{k}.mcap", f, "application/octet-stream"))
                                          for k, f in enumerate(files)]).json()
                accepted = time.perf_counter() - t0
                _wait_batch(base, batch["id"])
                ingest_s = time.perf_counter() - t0
                print(f"batch: {args.batch_files} MCAP files, {total_mb:.0f} MB; accepted in {accepted:.2f} s, "
                      f"diagnosed in {ingest_s:.2f} s = {total_mb / ingest_s:.0f} MB/s; raw reader "
                      f"{total_mb / reader_s:.0f} MB/s; ratio {ingest_s / reader_s:.1f}x")
            if "upload" in args.only:
                _healthz_during_upload(base, args.upload_gb)
            if "report" in args.only:
                _reports(base, body)
            if "failfast" in args.only:
                _fail_fast(Path(tmp) / "data", port, env, Path(tmp))
            if "queue" in args.only:
                _library_behind_batch_files(base, 10)
        finally:
            for proc in procs:
                proc.send_signal(signal.SIGTERM)
            for proc in procs:
                proc.wait(timeout=120)


@contextlib.contextmanager
def _database(args: argparse.Namespace) -> Iterator[str | None]:
    """The PostgreSQL URL the instances share (None: SQLite); a fresh schema on the test server by default."""
    if not args.instances:
        yield None
        return
    if args.database_url:
        yield args.database_url
        return
    import psycopg

    server, schema = "postgresql://postgres@127.0.0.1:5432/test", f"bench_{os.getpid()}"
    with psycopg.connect(server, autocommit=True) as conn:
        conn.execute(f"CREATE SCHEMA {schema}")
    try:
        yield f"{server}?options=-csearch_path%3D{schema}"
    finally:
        with psycopg.connect(server, autocommit=True) as conn:
            conn.execute(f"DROP SCHEMA {schema} CASCADE")


if __name__ == "__main__":
    main()
