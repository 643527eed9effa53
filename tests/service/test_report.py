"""Reports: drawn once (hand-written SVG, no plotting library), stored, then served as stored."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import pytest

from service.report import REPORT_VERSION, render_report
from tests.service.conftest import npz_bytes, record


@pytest.fixture
def client(shared_client):
    """These tests do not depend on each other's state: one app for the module."""
    return shared_client


def test_a_report_is_rendered_once_then_served_from_the_database(client, monkeypatch):
    engine = client.app.state.engine
    first = client.post("/v1/machines/paper/diagnoses", content=npz_bytes(record(seed=1))).json()
    page = client.get(first["report_url"])
    assert page.status_code == 200 and "immutable" in page.headers["cache-control"]
    assert engine.repo.report(first["id"], version=REPORT_VERSION) == page.text

    def no_render(*args):
        raise AssertionError("a stored report was rendered again")

    client.post("/v1/machines/paper/diagnoses", content=npz_bytes(record(seed=2)))  # the trend moves on ...
    monkeypatch.setattr(engine, "run_in_pool", no_render)
    assert client.get(first["report_url"]).text == page.text  # ... the stored page does not


def test_concurrent_first_requests_render_the_report_once(client, monkeypatch):
    engine = client.app.state.engine
    diagnosis = client.post("/v1/machines/paper/diagnoses", content=npz_bytes(record(seed=3))).json()
    renders = []
    real = engine.run_in_pool

    async def counting(fn, *args):
        renders.append(fn)
        return await real(fn, *args)

    monkeypatch.setattr(engine, "run_in_pool", counting)
    pages: list[str] = []
    threads = [threading.Thread(target=lambda: pages.append(client.get(diagnosis["report_url"]).text))
               for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    assert len(renders) == 1 and len(set(pages)) == 1 and len(pages) == 4


def test_rendering_in_threads_uses_no_plotting_library():
    code = """
import json, sys, threading, time
sys.path.insert(0, '.')
from service.report import render_report
from tests.service.test_report import _doc
doc = _doc()
pages = []
threads = [threading.Thread(target=lambda k=k: pages.append(render_report(
    {'id': f'dx_{k}', 'created': time.time(), 'doc': doc}, {'id': 'paper', 'name': 'p'}, []))) for k in range(3)]
[t.start() for t in threads]
[t.join() for t in threads]
assert len(pages) == 3 and all(p.count('id="spectrum-') >= 3 for p in pages)
assert 'matplotlib.pyplot' not in sys.modules, 'pyplot was imported'
assert 'matplotlib' not in sys.modules, 'the report needs no plotting library'
print('ok')
"""
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert result.stdout.strip().endswith("ok"), result.stderr[-2000:]


def _doc() -> dict:
    """A diagnosis document of a simulated record (bases computed by the simulator, no library needed)."""
    from diagnostics.pipeline import diagnose
    from simulator.bases import SimulatorBases
    from simulator.examples import reference_rig

    return diagnose(record(), SimulatorBases(reference_rig()), coupling_stations=(4, 5)).to_dict()


def test_the_trend_ends_at_the_diagnosis_of_the_report():
    doc = _doc()
    now = time.time()
    trend = [{"id": f"dx_{k}", "created": now - 60 * (5 - k), "offset_m": 2e-4, "angle_rad": 4e-3} for k in range(5)]
    page = render_report({"id": "dx_4", "created": now, "doc": doc}, {"id": "paper", "name": "p"}, trend)
    assert "up to this one" in page and 'id="trend-offset"' in page and 'id="trend-angle"' in page
