-- A machine's metadata (speed range, keyphasor, rotation, measurement points, clearances) as JSON text; the
-- plot data of each diagnosis (orbit, centreline, waveform) and its point of the machine-history plots (trend,
-- Bode, polar), so those plots need neither the record nor a re-analysis (issue 16; SQLite's migration 3).
ALTER TABLE machines ADD COLUMN metadata TEXT;
CREATE TABLE diagnosis_plots (
    diagnosis_id TEXT PRIMARY KEY,
    machine_id TEXT NOT NULL,
    created DOUBLE PRECISION NOT NULL,
    history TEXT NOT NULL,
    plots TEXT NOT NULL
);
CREATE INDEX diagnosis_plots_machine ON diagnosis_plots (machine_id, created);
