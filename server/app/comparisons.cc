#include "server/app/comparisons.h"

#include <fstream>
#include <set>
#include <sstream>
#include <vector>

#include "api/comparison.h"
#include "api/problem.h"
#include "server/app/common.h"
#include "server/http/message.h"
#include "server/store/strings.h"

namespace citymesh::server {
namespace {

using nlohmann::json;

absl::Status ComparisonNotFound(const std::string& id) {
  return HttpError(404, "not-found", Cat("no comparison '", id, "'"), "comparisonID");
}

// The job ids of a request body, checked for shape; the reports are checked later.
absl::StatusOr<std::vector<std::string>> RequestedJobs(const json& body) {
  if (!body.is_object()) {
    return HttpError(400, "invalid-body", "the body must be a JSON object {\"jobs\": [...]}", "");
  }
  for (const auto& [key, value] : body.items()) {
    if (key != "jobs") {
      return HttpError(400, "invalid-body", Cat("unknown member '", key, "' (only \"jobs\")"),
                       "/" + key);
    }
  }
  if (!body.contains("jobs") || !body["jobs"].is_array()) {
    return HttpError(400, "invalid-body", "\"jobs\" must be an array of job ids", "/jobs");
  }
  const json& jobs = body["jobs"];
  if (jobs.size() < 2 || jobs.size() > 12) {
    return HttpError(400, "invalid-body",
                     Cat("a comparison needs 2 to 12 jobs, got ", jobs.size()), "/jobs");
  }
  std::vector<std::string> ids;
  std::set<std::string> seen;
  for (size_t i = 0; i < jobs.size(); ++i) {
    const std::string field = Cat("/jobs/", i);
    if (!jobs[i].is_string() || jobs[i].get_ref<const std::string&>().empty() ||
        jobs[i].get_ref<const std::string&>().size() > 200) {
      return HttpError(400, "invalid-body", "a job id must be a non-empty string", field);
    }
    const std::string& id = jobs[i].get_ref<const std::string&>();
    if (!seen.insert(id).second) {
      return HttpError(400, "invalid-body", Cat("job '", id, "' is listed twice"), field);
    }
    ids.push_back(id);
  }
  return ids;
}

absl::StatusOr<json> ReadReport(const BlobRef& blob, const std::string& job,
                                const std::string& field) {
  if (blob.size > Comparisons::kMaxReportBytes) {
    return HttpError(422, "not-comparable",
                     Cat("report.json of job '", job, "' is ", blob.size, " bytes, more than ",
                         Comparisons::kMaxReportBytes, " this server reads"),
                     field);
  }
  std::ifstream in(blob.path, std::ios::binary);
  std::ostringstream text;
  text << in.rdbuf();
  if (!in.good() && !in.eof()) {
    return absl::InternalError(Cat("cannot read ", blob.path.string()));
  }
  json report = json::parse(text.str(), nullptr, false);
  if (report.is_discarded()) {
    return HttpError(422, "not-comparable", Cat("report.json of job '", job, "' is not JSON"),
                     field);
  }
  return report;
}

}  // namespace

absl::StatusOr<json> Comparisons::Create(const std::string& tenant, const std::string& body) {
  absl::StatusOr<json> parsed = ParseJsonBody(body);
  if (!parsed.ok()) return parsed.status();
  absl::StatusOr<std::vector<std::string>> jobs = RequestedJobs(*parsed);
  if (!jobs.ok()) return jobs.status();

  std::vector<api::ComparedReport> reports;
  for (size_t i = 0; i < jobs->size(); ++i) {
    const std::string& job = (*jobs)[i];
    const std::string field = Cat("/jobs/", i);
    absl::StatusOr<json> status = scheduler_.Status(tenant, job);
    if (!status.ok()) return WithProblemField(status.status(), field);
    const std::string state = status->value("status", "");
    if (state != "successful") {
      return HttpError(409, "job-not-finished",
                       Cat("job '", job, "' is ", state, "; only successful jobs can be compared"),
                       field);
    }
    absl::StatusOr<BlobRef> blob = scheduler_.Artifact(tenant, job, "report.json");
    if (!blob.ok()) {
      if (HttpStatusOf(blob.status()) != 404) return blob.status();
      return HttpError(409, "no-report",
                       Cat("job '", job,
                           "' has no report.json (it ran without the evaluate stage)"),
                       field);
    }
    absl::StatusOr<json> report = ReadReport(*blob, job, field);
    if (!report.ok()) return report.status();
    reports.push_back({.job = job, .report = std::move(*report)});
  }
  absl::StatusOr<json> comparison = api::CompareReports(reports);
  if (!comparison.ok()) {
    if (comparison.status().code() != absl::StatusCode::kInvalidArgument) {
      return comparison.status();
    }
    return HttpError(422, "not-comparable", std::string(comparison.status().message()),
                     api::FieldOf(comparison.status()));
  }

  const std::string id = NewId("cmp_");
  const int64_t now = NowMs();
  (*comparison)["id"] = id;
  (*comparison)["created"] = Rfc3339(now);
  absl::Status write = store_.Write([&](Conn& c) -> absl::Status {
    c.Prepare(
         "INSERT INTO comparisons (id, tenant_id, jobs_json, result_json, created_ms) VALUES "
         "(?, ?, ?, ?, ?)")
        .BindAll(id, tenant, json(*jobs).dump(), comparison->dump(), now)
        .Run();
    return absl::OkStatus();
  });
  if (!write.ok()) return write;
  return comparison;
}

absl::StatusOr<json> Comparisons::Get(const std::string& tenant, const std::string& id) {
  json comparison;
  absl::Status read = store_.Read([&](Conn& c) -> absl::Status {
    auto s = c.Prepare("SELECT result_json FROM comparisons WHERE id = ? AND tenant_id = ?")
                 .BindAll(id, tenant);
    if (!s.Step()) return ComparisonNotFound(id);
    comparison = json::parse(s.Text(0), nullptr, false);
    if (comparison.is_discarded()) {
      return absl::DataLossError(Cat("comparison ", id, ": stored JSON is damaged"));
    }
    return absl::OkStatus();
  });
  if (!read.ok()) return read;
  return comparison;
}

absl::StatusOr<json> Comparisons::List(const std::string& tenant, int64_t limit, int64_t offset,
                                       int64_t* total) {
  json items = json::array();
  absl::Status read = store_.Read([&](Conn& c) -> absl::Status {
    auto count = c.Prepare("SELECT count(*) FROM comparisons WHERE tenant_id = ?").BindAll(tenant);
    *total = count.Step() ? count.Int(0) : 0;
    auto s = c.Prepare(
                  "SELECT id, result_json FROM comparisons WHERE tenant_id = ? "
                  "ORDER BY created_ms DESC, id LIMIT ? OFFSET ?")
                 .BindAll(tenant, limit, offset);
    while (s.Step()) {
      const json stored = json::parse(s.Text(1), nullptr, false);
      json item = {{"id", s.Text(0)}};
      if (stored.is_object()) {
        item["created"] = stored.value("created", "");
        item["block"] = stored.value("block", "");
        item["jobs"] = json::array();
        item["labels"] = json::array();
        for (const json& column : stored.value("columns", json::array())) {
          item["jobs"].push_back(column.value("job", ""));
          item["labels"].push_back(column.value("label", ""));
        }
      }
      item["links"] = {{{"href", "/v1/comparisons/" + s.Text(0)},
                        {"rel", "self"},
                        {"type", "application/json"}},
                       {{"href", "/v1/comparisons/" + s.Text(0) + "/report.html"},
                        {"rel", "alternate"},
                        {"type", "text/html"}}};
      items.push_back(std::move(item));
    }
    return absl::OkStatus();
  });
  if (!read.ok()) return read;
  return items;
}

absl::Status Comparisons::Delete(const std::string& tenant, const std::string& id) {
  return store_.Write([&](Conn& c) -> absl::Status {
    c.Prepare("DELETE FROM comparisons WHERE id = ? AND tenant_id = ?").BindAll(id, tenant).Run();
    if (c.Changes() == 0) return ComparisonNotFound(id);
    return absl::OkStatus();
  });
}

}  // namespace citymesh::server
