-- citymesh store, version 1: tenants, tokens, datasets, files, jobs, stages, tasks, attempts,
-- artifacts, events. Times are Unix milliseconds (INTEGER); ids are opaque strings.

CREATE TABLE tenants (
  id          TEXT PRIMARY KEY,
  created_ms  INTEGER NOT NULL
);

-- Bearer tokens are kept only as the hex SHA-256 of the token, so a leaked database does not
-- leak usable credentials.
CREATE TABLE tokens (
  sha256      TEXT PRIMARY KEY,
  kind        TEXT NOT NULL CHECK (kind IN ('user', 'worker')),
  tenant_id   TEXT NOT NULL REFERENCES tenants(id) ON DELETE CASCADE,
  created_ms  INTEGER NOT NULL
);

CREATE TABLE datasets (
  id          TEXT PRIMARY KEY,
  tenant_id   TEXT NOT NULL REFERENCES tenants(id) ON DELETE CASCADE,
  name        TEXT NOT NULL,
  status      TEXT NOT NULL CHECK (status IN ('uploading', 'ready')),
  created_ms  INTEGER NOT NULL,
  updated_ms  INTEGER NOT NULL
);
CREATE INDEX datasets_by_tenant ON datasets(tenant_id, created_ms);

-- One row per file the manifest references (plus block.json). stored_bytes is the durable length
-- of the partial upload; complete = 1 once the file is verified and renamed to its final name.
CREATE TABLE files (
  dataset_id      TEXT NOT NULL REFERENCES datasets(id) ON DELETE CASCADE,
  path            TEXT NOT NULL,
  expected_sha256 TEXT,
  size            INTEGER,
  stored_bytes    INTEGER NOT NULL DEFAULT 0,
  complete        INTEGER NOT NULL DEFAULT 0 CHECK (complete IN (0, 1)),
  sha256          TEXT,
  PRIMARY KEY (dataset_id, path)
);

-- dataset_id is not a foreign key: a finished job outlives the deletion of its dataset.
CREATE TABLE jobs (
  id           TEXT PRIMARY KEY,
  tenant_id    TEXT NOT NULL REFERENCES tenants(id) ON DELETE CASCADE,
  dataset_id   TEXT NOT NULL,
  status       TEXT NOT NULL
               CHECK (status IN ('accepted', 'running', 'successful', 'failed', 'dismissed')),
  options_json TEXT NOT NULL,
  message      TEXT NOT NULL DEFAULT '',
  progress     REAL NOT NULL DEFAULT 0,
  created_ms   INTEGER NOT NULL,
  started_ms   INTEGER,
  finished_ms  INTEGER,
  updated_ms   INTEGER NOT NULL
);
CREATE INDEX jobs_by_tenant ON jobs(tenant_id, created_ms);
CREATE INDEX jobs_by_dataset ON jobs(dataset_id);

CREATE TABLE stages (
  job_id      TEXT NOT NULL REFERENCES jobs(id) ON DELETE CASCADE,
  name        TEXT NOT NULL,
  position    INTEGER NOT NULL,
  status      TEXT NOT NULL CHECK (status IN ('waiting', 'queued', 'running', 'successful',
                                              'failed', 'skipped', 'dismissed')),
  cost_weight REAL NOT NULL,
  tasks       INTEGER NOT NULL DEFAULT 0,
  tasks_done  INTEGER NOT NULL DEFAULT 0,
  attempts    INTEGER NOT NULL DEFAULT 0,
  progress    REAL NOT NULL DEFAULT 0,
  message     TEXT NOT NULL DEFAULT '',
  PRIMARY KEY (job_id, name)
);

CREATE TABLE tasks (
  id               TEXT PRIMARY KEY,
  job_id           TEXT NOT NULL REFERENCES jobs(id) ON DELETE CASCADE,
  stage            TEXT NOT NULL,
  idx              INTEGER NOT NULL,
  count            INTEGER NOT NULL,
  status           TEXT NOT NULL
                   CHECK (status IN ('queued', 'running', 'done', 'failed', 'dismissed')),
  attempt          INTEGER NOT NULL DEFAULT 0,
  lease_id         TEXT,
  lease_expires_ms INTEGER,
  worker           TEXT,
  not_before_ms    INTEGER NOT NULL DEFAULT 0,
  progress         REAL NOT NULL DEFAULT 0,
  message          TEXT NOT NULL DEFAULT '',
  summary_json     TEXT,
  FOREIGN KEY (job_id, stage) REFERENCES stages(job_id, name) ON DELETE CASCADE
);
CREATE INDEX tasks_queue ON tasks(status, not_before_ms);
CREATE INDEX tasks_by_job ON tasks(job_id, stage, idx);

CREATE TABLE attempts (
  id          INTEGER PRIMARY KEY,
  task_id     TEXT NOT NULL REFERENCES tasks(id) ON DELETE CASCADE,
  attempt     INTEGER NOT NULL,
  lease_id    TEXT NOT NULL,
  worker      TEXT NOT NULL,
  started_ms  INTEGER NOT NULL,
  finished_ms INTEGER,
  outcome     TEXT,
  message     TEXT NOT NULL DEFAULT ''
);
CREATE INDEX attempts_by_task ON attempts(task_id);

-- Outputs a worker uploaded under a lease, before the task completes and they become artifacts.
CREATE TABLE task_outputs (
  task_id   TEXT NOT NULL REFERENCES tasks(id) ON DELETE CASCADE,
  lease_id  TEXT NOT NULL,
  name      TEXT NOT NULL,
  sha256    TEXT NOT NULL,
  size      INTEGER NOT NULL,
  blob_path TEXT NOT NULL,
  PRIMARY KEY (task_id, lease_id, name)
);

CREATE TABLE artifacts (
  job_id     TEXT NOT NULL REFERENCES jobs(id) ON DELETE CASCADE,
  name       TEXT NOT NULL,
  stage      TEXT NOT NULL,
  sha256     TEXT NOT NULL,
  size       INTEGER NOT NULL,
  blob_path  TEXT NOT NULL,
  created_ms INTEGER NOT NULL,
  PRIMARY KEY (job_id, name)
);

CREATE TABLE events (
  id       INTEGER PRIMARY KEY,
  job_id   TEXT NOT NULL REFERENCES jobs(id) ON DELETE CASCADE,
  time_ms  INTEGER NOT NULL,
  kind     TEXT NOT NULL CHECK (kind IN ('log', 'state')),
  text     TEXT NOT NULL
);
CREATE INDEX events_by_job ON events(job_id, id);
