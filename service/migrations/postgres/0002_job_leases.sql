-- Several instances on one database: a running job names the instance that claimed it and how long that
-- claim lasts (unix s, the database's clock); one whose lease ran out goes back to the queue.
ALTER TABLE jobs ADD COLUMN claimed_by TEXT;
ALTER TABLE jobs ADD COLUMN lease_until DOUBLE PRECISION;
UPDATE jobs SET lease_until = 0 WHERE status = 'running';
CREATE INDEX jobs_leases ON jobs (lease_until) WHERE status = 'running';
