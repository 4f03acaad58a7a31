// Platform comparisons (issue [G] item 3, POST /v1/comparisons): several successful jobs of one
// block, each run with its own job option "platforms", compared region by region
// (api/comparison.h). The table is computed once, from the jobs' report.json artifacts, and
// stored whole in SQLite (schema/0004_comparisons.sql), so it stays what it was when the user
// made it; the HTML page is rendered from the stored table on request.
#pragma once

#include <cstdint>
#include <string>

#include "absl/status/statusor.h"
#include "nlohmann/json.hpp"
#include "server/app/scheduler.h"
#include "server/store/db.h"

namespace citymesh::server {

class Comparisons {
 public:
  // report.json artifacts larger than this are refused rather than read into memory.
  static constexpr int64_t kMaxReportBytes = int64_t{64} << 20;

  Comparisons(Store& store, Scheduler& scheduler) : store_(store), scheduler_(scheduler) {}

  // Body {"jobs": ["job_…", …]} (2–12 distinct ids of the tenant's jobs) → the comparison, with
  // "id" and "created". 400 for a malformed body, 404 for a job the tenant does not have, 409 for
  // a job that has not succeeded or has no report.json, 422 when the reports cannot be compared
  // (another block, no reference cloud); the field names the job at fault ("/jobs/1").
  absl::StatusOr<nlohmann::json> Create(const std::string& tenant, const std::string& body);
  absl::StatusOr<nlohmann::json> Get(const std::string& tenant, const std::string& id);
  // Newest first: {"id", "created", "block", "jobs", "labels"} per comparison.
  absl::StatusOr<nlohmann::json> List(const std::string& tenant, int64_t limit, int64_t offset,
                                      int64_t* total);
  absl::Status Delete(const std::string& tenant, const std::string& id);

 private:
  Store& store_;
  Scheduler& scheduler_;
};

}  // namespace citymesh::server
