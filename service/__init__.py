"""The couplingdx REST service (FastAPI) and command line.

| module       | holds                                                                                 |
|--------------|---------------------------------------------------------------------------------------|
| app          | `create_app(settings)`: routers, error handlers, limits, metrics, offline docs         |
| routes/      | the HTTP routes: machines, diagnoses, batches, jobs, health                            |
| engine       | what the service does apart from HTTP: libraries, diagnoses, batch jobs, reports       |
| worker       | what runs in the diagnosis worker processes (or on Dask): read, diagnose, plot data    |
| jobs         | the job runner: lanes, leases and heartbeats, a janitor                                |
| repository   | the `Repository` interface of the database; `storage` (SQLite), `postgres` (PostgreSQL) |
| migrations/  | the PostgreSQL schema as numbered SQL files                                            |
| blobs        | content-addressed upload stores: the local directory; `s3blobs` an S3-compatible bucket |
| uploads      | multipart uploads streamed into the blob store; `parsed` records kept for retries      |
| libraries    | signature libraries of the service: where they live, whether usable, building one      |
| report       | the HTML report; `plots` the engineer's plots as JSON and SVG; `svg` the chart writer   |
| metrics      | Prometheus metrics; `logs` JSON-line logs                                              |
| schemas      | the API models (pydantic); `errors`, `exceptions` the mapping of errors to HTTP        |
| security     | API keys; `keys` their command line; `deps` the routes' dependencies                   |
| settings     | settings from the environment; `server` runs uvicorn and fails fast                    |
| cli/         | `main(argv)`: the `couplingdx` command (simulate, library, records, diagnose, serve, keys) |
"""

__all__: list[str] = []
