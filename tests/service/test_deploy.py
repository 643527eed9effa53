"""The deployment files, checked by parsing them (Docker cannot run here): the compose file's services and
mounts, Prometheus scraping the service, Grafana's datasources and dashboard provisioning, and a dashboard
whose every query names metrics, labels and routes the service really has."""

from __future__ import annotations

import json
import re
from pathlib import Path
from urllib.parse import urlparse

import pytest
import yaml
from prometheus_client.parser import text_string_to_metric_families

from tests.service.conftest import npz_bytes, record

ROOT = Path(__file__).resolve().parents[2]
DEPLOY = ROOT / "deploy"


def _yaml(path: Path):
    return yaml.safe_load(path.read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def compose():
    return _yaml(DEPLOY / "docker-compose.yml")


def _mounts(service: dict) -> dict[str, Path]:
    """Container path -> host path (relative to deploy/) of a service's bind mounts."""
    out = {}
    for volume in service.get("volumes", []):
        source, target = volume.split(":")[:2]
        if source.startswith("."):
            out[target] = (DEPLOY / source).resolve()
    return out


def _container(url: str) -> tuple[str, int]:
    parsed = urlparse(url if "//" in url else f"http://{url}")
    return parsed.hostname or "", parsed.port or 80


def test_compose_runs_the_service_prometheus_and_grafana(compose):
    services = compose["services"]
    assert set(services) == {"couplingdx", "prometheus", "grafana"}
    app = services["couplingdx"]
    assert (DEPLOY / app["build"]["context"] / app["build"]["dockerfile"]).resolve() == ROOT / "Dockerfile"
    env = app["environment"]
    assert env["COUPLINGDX_HOST"] == "0.0.0.0" and env["COUPLINGDX_CACHE_DIR"].startswith(env["COUPLINGDX_DATA_DIR"])
    assert any(v.split(":")[1] == env["COUPLINGDX_DATA_DIR"] for v in app["volumes"])  # data and libraries persist
    assert app["ports"] == [f"{env['COUPLINGDX_PORT']}:{env['COUPLINGDX_PORT']}"]
    assert "/readyz" in " ".join(app["healthcheck"]["test"])
    for name in ("prometheus", "grafana"):
        for host in _mounts(services[name]).values():
            assert host.exists(), f"{name} mounts {host}, which is not in the repository"
    assert set(compose["volumes"]) >= {"couplingdx-data", "prometheus-data", "grafana-data"}


def test_prometheus_scrapes_the_service(compose, client):
    mounts = _mounts(compose["services"]["prometheus"])
    config = _yaml(mounts["/etc/prometheus/prometheus.yml"])
    (job,) = config["scrape_configs"]
    (target,) = job["static_configs"][0]["targets"]
    host, port = _container(target)
    assert host == "couplingdx" and port == int(compose["services"]["couplingdx"]["environment"]["COUPLINGDX_PORT"])
    assert client.get(job["metrics_path"]).status_code == 200  # and it needs no API key


def test_grafana_provisions_both_datasources_and_the_dashboards(compose):
    grafana = compose["services"]["grafana"]
    mounts = _mounts(grafana)
    provisioning = mounts["/etc/grafana/provisioning"]
    sources = {d["uid"]: d for f in (provisioning / "datasources").glob("*.yml") for d in _yaml(f)["datasources"]}
    assert _container(sources["prometheus"]["url"]) == ("prometheus", 9090)
    api = sources["couplingdx-api"]
    assert _container(api["url"])[0] == "couplingdx" and api["jsonData"]["httpHeaderName1"] == "X-API-Key"
    assert api["secureJsonData"]["httpHeaderValue1"] == "$COUPLINGDX_API_KEY"
    assert "COUPLINGDX_API_KEY" in grafana["environment"]
    assert "yesoreyeram-infinity-datasource" in grafana["environment"]["GF_INSTALL_PLUGINS"]
    (provider,) = [p for f in (provisioning / "dashboards").glob("*.yml") for p in _yaml(f)["providers"]]
    assert mounts[provider["options"]["path"]] == DEPLOY / "grafana" / "dashboards"
    assert list((DEPLOY / "grafana" / "dashboards").glob("*.json"))


def _dashboard() -> dict:
    return json.loads((DEPLOY / "grafana" / "dashboards" / "couplingdx.json").read_text(encoding="utf-8"))


def _targets(dashboard: dict):
    for panel in dashboard["panels"]:
        for target in panel.get("targets", []):
            yield panel, target


def test_every_dashboard_query_names_metrics_and_labels_the_service_exports(client):
    client.post("/v1/machines/paper/diagnoses", content=npz_bytes(record()))
    client.get("/readyz")
    exported: dict[str, set[str]] = {}
    for family in text_string_to_metric_families(client.get("/metrics").text):
        for sample in family.samples:
            exported.setdefault(sample.name, set()).update(sample.labels)
            exported.setdefault(family.name, set()).update(sample.labels)
    dashboard = _dashboard()
    variable = dashboard["templating"]["list"][0]
    queries = [variable["definition"]] + [t["expr"] for _, t in _targets(dashboard) if "expr" in t]
    assert len(queries) > 10
    for query in queries:
        names = re.findall(r"\bcouplingdx_[a-z_]+", query)
        assert names, query
        for name in names:
            assert name in exported, f"{name} (in {query!r}) is not exported"
        for labels in re.findall(r"\{([^}]*)\}", query):
            for label in re.findall(r"(\w+)\s*(?:=~|!=|=)", labels):
                assert label in exported[names[0]], f"label {label} of {names[0]} (in {query!r})"
        for label in re.findall(r"by \(([^)]*)\)", query):
            assert {x.strip() for x in label.split(",")} <= exported[names[0]] | {"le"}, query
    assert re.search(r"label_values\((\w+), (\w+)\)", variable["definition"]).group(2) == "machine"


def test_the_trend_panels_call_a_documented_route_with_documented_fields(client):
    schema = client.get("/openapi.json").json()
    calls = [t for _, t in _targets(_dashboard()) if t.get("datasource", {}).get("uid") == "couplingdx-api"]
    assert calls
    fields = set(schema["components"]["schemas"]["DiagnosisSummary"]["properties"])
    for target in calls:
        route = re.sub(r"\$\{machine\}", "{machine_id}", target["url"])
        operation = schema["paths"][route]["get"]
        documented = {p["name"] for p in operation["parameters"]}
        assert {p["key"] for p in target["url_options"]["params"]} <= documented
        assert target["root_selector"] == "data" and {c["selector"] for c in target["columns"]} <= fields
        r = client.get(route.replace("{machine_id}", "paper"), params={"since": 0, "until": 4e9, "limit": 10000})
        assert r.status_code == 200 and "data" in r.json()


def test_the_image_runs_unprivileged_with_its_data_in_the_volume():
    lines = [line.strip() for line in (ROOT / "Dockerfile").read_text().splitlines()]
    assert "USER couplingdx" in lines and 'VOLUME ["/data"]' in lines and "EXPOSE 8000" in lines
    text = "\n".join(lines)
    assert "COUPLINGDX_CACHE_DIR=/data/cache" in text and "/healthz" in text and "STOPSIGNAL SIGTERM" in text


FLEET = DEPLOY / "fleet"


def _defaults(value):
    """A compose value with its ``${VAR:-default}`` interpolations replaced by their defaults (no .env)."""
    if isinstance(value, dict):
        return {k: _defaults(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_defaults(v) for v in value]
    return re.sub(r"\$\{\w+:-([^}]*)\}", r"\1", value) if isinstance(value, str) else value


@pytest.fixture(scope="module")
def fleet():
    return _defaults(_yaml(FLEET / "docker-compose.yml"))


def _fleet_mounts(service: dict) -> dict[str, Path]:
    return {target: (FLEET / source).resolve() for source, target in
            (v.split(":")[:2] for v in service.get("volumes", [])) if source.startswith(".")}


def test_the_fleet_runs_postgres_minio_two_instances_dask_a_balancer_prometheus_and_grafana(fleet):
    services = fleet["services"]
    assert set(services) == {"couplingdx-1", "couplingdx-2", "couplingdx", "postgres", "minio", "minio-init",
                             "dask-scheduler", "dask-worker", "prometheus", "grafana"}
    seen: set[str] = set()

    def visit(name: str, path: tuple[str, ...]) -> None:  # depends_on must not loop, and name real services
        assert name in services and name not in path, f"depends_on cycle or unknown service: {path + (name,)}"
        for dep in services[name].get("depends_on", []):
            visit(dep, path + (name,))
        seen.add(name)

    for name in services:
        visit(name, ())
    for name, service in services.items():
        for host in _fleet_mounts(service).values():
            assert host.exists(), f"{name} mounts {host}, which is not in the repository"
    assert services["dask-worker"]["deploy"]["replicas"] >= 2
    extras = set(re.findall(r"^(\w+) = \[", (ROOT / "pyproject.toml").read_text(), flags=re.M))
    build = services["couplingdx-1"]["build"]
    assert (FLEET / build["context"] / build["dockerfile"]).resolve() == ROOT / "Dockerfile"
    assert set(build["args"]["EXTRAS"].split(",")) == {"postgres", "s3", "dask"} <= extras
    assert 'ARG EXTRAS' in (ROOT / "Dockerfile").read_text()
    for name in ("dask-scheduler", "dask-worker"):  # the same image: workers run couplingdx's functions
        assert services[name]["image"] == services["couplingdx-1"]["image"] and services[name]["build"] == build


def test_each_instance_is_configured_for_the_shared_database_bucket_and_scheduler(fleet):
    from service.settings import Settings

    services = fleet["services"]
    envs = [services[f"couplingdx-{k}"]["environment"] for k in (1, 2)]
    assert envs[0] == envs[1] and services["couplingdx-1"]["volumes"] == services["couplingdx-2"]["volumes"]
    env = envs[0]
    settings = Settings(**{k.removeprefix("COUPLINGDX_").lower(): v for k, v in env.items()
                           if k.startswith("COUPLINGDX_")})  # every variable is a real setting, with a legal value
    db = urlparse(settings.database_url)
    pg = services["postgres"]["environment"]
    assert (db.hostname, db.port, db.path.strip("/")) == ("postgres", 5432, pg["POSTGRES_DB"])
    assert (db.username, db.password) == (pg["POSTGRES_USER"], pg["POSTGRES_PASSWORD"])
    assert pg["POSTGRES_USER"] in services["postgres"]["healthcheck"]["test"]
    bucket = settings.blob_url.removeprefix("s3://").split("/")[0]
    assert f"mc mb --ignore-existing fleet/{bucket}" in services["minio-init"]["entrypoint"][-1]
    assert _container(settings.s3_endpoint_url) == ("minio", 9000)
    minio = services["minio"]["environment"]
    assert (env["AWS_ACCESS_KEY_ID"], env["AWS_SECRET_ACCESS_KEY"]) == (minio["MINIO_ROOT_USER"],
                                                                       minio["MINIO_ROOT_PASSWORD"])
    scheduler = services["dask-scheduler"]["entrypoint"]
    assert _container(settings.dask_address.replace("tcp://", "http://")) == (
        "dask-scheduler", int(scheduler[scheduler.index("--port") + 1]))
    assert services["dask-worker"]["entrypoint"][2] == settings.dask_address
    data = next(v for v in services["couplingdx-1"]["volumes"] if v.split(":")[1] == str(settings.data_dir))
    assert data in services["dask-worker"]["volumes"]  # workers read libraries and uploads at the same paths
    assert services["dask-worker"]["environment"]["COUPLINGDX_CACHE_DIR"] == str(settings.cache_dir)
    assert str(settings.cache_dir).startswith(str(settings.data_dir))
    for k in (1, 2):
        depends = services[f"couplingdx-{k}"]["depends_on"]
        assert depends["postgres"]["condition"] == "service_healthy"
        assert depends["minio-init"]["condition"] == "service_completed_successfully"


def test_gauges_read_from_the_shared_database_show_one_series_however_many_instances_export_them():
    """Every instance of a fleet exports the per-machine and job gauges, read from the one database: the
    dashboard folds the copies (max without instance), so a fleet draws one line per machine, not one each."""
    queries = [t["expr"] for _, t in _targets(_dashboard()) if "expr" in t]
    shared = [q for q in queries if re.search(r"couplingdx_(machine_|jobs\b)", q)]
    assert len(shared) >= 10
    for query in shared:
        for name in re.findall(r"couplingdx_(?:machine_[a-z_]+|jobs)\b(?:\{[^}]*\})?", query):
            assert f"max without (instance, job) ({name})" in query, query


def test_the_balancer_spreads_over_both_instances_and_prometheus_scrapes_each(fleet):
    services = fleet["services"]
    balancer = services["couplingdx"]
    conf = _fleet_mounts(balancer)["/etc/nginx/nginx.conf"].read_text()
    upstream = re.search(r"upstream (\w+) \{(.*?)\}", conf, flags=re.S)
    servers = set(re.findall(r"^\s*server ([\w.-]+:\d+)", upstream.group(2), flags=re.M))
    port = services["couplingdx-1"]["environment"]["COUPLINGDX_PORT"]
    assert servers == {f"couplingdx-1:{port}", f"couplingdx-2:{port}"}
    assert f"proxy_pass http://{upstream.group(1)};" in conf
    listen = re.search(r"listen (\d+);", conf).group(1)
    assert balancer["ports"] == [f"{listen}:{listen}"]
    limit = re.search(r"client_max_body_size (\d+)g;", conf).group(1)
    from service.settings import Settings

    assert int(limit) << 30 >= Settings().max_upload_bytes  # the service, not nginx, answers a too-large body
    assert "proxy_request_buffering off;" in conf
    config = _yaml(_fleet_mounts(services["prometheus"])["/etc/prometheus/prometheus.yml"])
    (job,) = config["scrape_configs"]
    assert set(job["static_configs"][0]["targets"]) == servers
    grafana = _fleet_mounts(services["grafana"])
    assert grafana["/etc/grafana/provisioning"] == DEPLOY / "grafana" / "provisioning"
    sources = {d["uid"]: d for f in (DEPLOY / "grafana" / "provisioning" / "datasources").glob("*.yml")
               for d in _yaml(f)["datasources"]}
    assert _container(sources["couplingdx-api"]["url"])[0] == "couplingdx"  # the balancer's name
    assert _container(sources["prometheus"]["url"])[0] in services
