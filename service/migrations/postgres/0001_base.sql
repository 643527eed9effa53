-- The state of couplingdx as SQLite keeps it after its migration 1 (service/storage.py), in PostgreSQL types:
-- times are unix seconds (double precision), documents and payloads JSON text (rows read back as SQLite's do).
CREATE TABLE machines (id TEXT PRIMARY KEY, name TEXT NOT NULL, rig_toml TEXT NOT NULL, rig_hash TEXT NOT NULL,
    created DOUBLE PRECISION NOT NULL, updated DOUBLE PRECISION NOT NULL);
CREATE TABLE libraries (rig_hash TEXT PRIMARY KEY, path TEXT, status TEXT NOT NULL, job_id TEXT, error TEXT,
    updated DOUBLE PRECISION NOT NULL);
CREATE TABLE uploads (sha256 TEXT PRIMARY KEY, size BIGINT NOT NULL, created DOUBLE PRECISION NOT NULL,
    processed INTEGER NOT NULL DEFAULT 0);
CREATE TABLE batches (id TEXT PRIMARY KEY, machine_id TEXT, created DOUBLE PRECISION NOT NULL);
CREATE TABLE batch_files (batch_id TEXT NOT NULL, position INTEGER NOT NULL, filename TEXT NOT NULL,
    sha256 TEXT NOT NULL, size BIGINT NOT NULL, status TEXT NOT NULL, n_records INTEGER, error TEXT, job_id TEXT,
    warnings TEXT, machines TEXT, PRIMARY KEY (batch_id, position));
CREATE INDEX batch_files_sha ON batch_files (sha256);
CREATE TABLE jobs (id TEXT PRIMARY KEY, kind TEXT NOT NULL, payload TEXT NOT NULL, status TEXT NOT NULL,
    progress DOUBLE PRECISION NOT NULL DEFAULT 0, error TEXT, result TEXT, attempts INTEGER NOT NULL DEFAULT 0,
    created DOUBLE PRECISION NOT NULL, updated DOUBLE PRECISION NOT NULL, lane TEXT NOT NULL DEFAULT 'batch',
    priority INTEGER NOT NULL DEFAULT 0, not_before DOUBLE PRECISION NOT NULL DEFAULT 0,
    max_attempts INTEGER NOT NULL DEFAULT 5, waiting_for TEXT, started DOUBLE PRECISION,
    finished DOUBLE PRECISION);
CREATE INDEX jobs_status ON jobs (status, created);
CREATE INDEX jobs_claim ON jobs (lane, status, priority DESC, created);
CREATE INDEX jobs_waiting ON jobs (waiting_for) WHERE waiting_for IS NOT NULL;
CREATE TABLE diagnoses (id TEXT PRIMARY KEY, machine_id TEXT NOT NULL, batch_id TEXT, source_sha256 TEXT,
    record_index INTEGER NOT NULL DEFAULT 0, created DOUBLE PRECISION NOT NULL, condition TEXT NOT NULL,
    confidence DOUBLE PRECISION NOT NULL, offset_m DOUBLE PRECISION NOT NULL, angle_rad DOUBLE PRECISION NOT NULL,
    doc TEXT NOT NULL, offset_low_m DOUBLE PRECISION, offset_high_m DOUBLE PRECISION,
    angle_low_rad DOUBLE PRECISION, angle_high_rad DOUBLE PRECISION, zone TEXT,
    UNIQUE (batch_id, source_sha256, record_index));
CREATE INDEX diagnoses_machine ON diagnoses (machine_id, created);
CREATE TABLE reports (diagnosis_id TEXT PRIMARY KEY, version INTEGER NOT NULL, html TEXT NOT NULL,
    created DOUBLE PRECISION NOT NULL);
CREATE TABLE api_keys (id TEXT PRIMARY KEY, name TEXT NOT NULL, hash TEXT NOT NULL UNIQUE,
    created DOUBLE PRECISION NOT NULL, revoked DOUBLE PRECISION);
