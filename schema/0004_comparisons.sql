-- version 4: platform comparisons (issue [G] item 3, POST /v1/comparisons). A comparison is a
-- snapshot: the table is computed once from the jobs' report.json artifacts when it is created and
-- stored whole, so it stays what the user saw even if a job is deleted later.
CREATE TABLE comparisons (
  id          TEXT PRIMARY KEY,
  tenant_id   TEXT NOT NULL REFERENCES tenants(id) ON DELETE CASCADE,
  jobs_json   TEXT NOT NULL,
  result_json TEXT NOT NULL,
  created_ms  INTEGER NOT NULL
);
CREATE INDEX comparisons_by_tenant ON comparisons(tenant_id, created_ms);
