#include "server/app/scheduler.h"

#include <algorithm>
#include <cmath>
#include <mutex>
#include <set>

#include "api/http_client.h"
#include "api/pipeline.h"
#include "api/schemas.h"
#include "server/app/common.h"
#include "server/http/message.h"
#include "server/store/strings.h"

namespace citymesh::server {
namespace {

absl::Status JobNotFound(const std::string& job) {
  return HttpError(404, "not-found", Cat("no job '", job, "'"), "jobID");
}

// Number of tasks a stage fans out into. `image_count` is the number of images in the
// dataset's manifest (only asked for by the stages that fan out per view group).
int TaskCount(const std::string& stage, const nlohmann::json& options,
              const std::function<int()>& image_count) {
  const auto integer_member = [&](const char* member, const char* field) -> std::optional<int> {
    const auto& object = options.value(member, nlohmann::json::object());
    if (object.is_object() && object.contains(field) && object[field].is_number_integer()) {
      return object[field].get<int>();
    }
    return std::nullopt;
  };
  if (stage == "testing_sleep")
    return std::clamp(integer_member("testing", "tasks").value_or(1), 1, 1000);
  if (stage == "dense") {
    // One task per group of reference views (worker/dense/stereo: task i takes the registered
    // views r with r % count == i), so a task's time and memory do not grow with the block.
    if (std::optional<int> tasks = integer_member("dense", "tasks"))
      return std::clamp(*tasks, 1, 1000);
    const int per_task = std::max(1, integer_member("dense", "views_per_task").value_or(24));
    return std::clamp((image_count() + per_task - 1) / per_task, 1, 1000);
  }
  return 1;
}

struct TaskRow {
  std::string id, job, stage, status, lease_id;
  int64_t index = 0, count = 0, attempt = 0;
  std::optional<int64_t> lease_expires;
  bool found = false;
};

TaskRow LoadTask(Conn& c, const std::string& task) {
  TaskRow row;
  auto s = c.Prepare(
                "SELECT id, job_id, stage, status, COALESCE(lease_id, ''), idx, count, attempt, "
                "lease_expires_ms FROM tasks WHERE id = ?")
               .BindAll(task);
  if (s.Step()) {
    row.found = true;
    row.id = s.Text(0);
    row.job = s.Text(1);
    row.stage = s.Text(2);
    row.status = s.Text(3);
    row.lease_id = s.Text(4);
    row.index = s.Int(5);
    row.count = s.Int(6);
    row.attempt = s.Int(7);
    row.lease_expires = s.OptInt(8);
  }
  return row;
}

std::string JobTenant(Conn& c, const std::string& job) {
  auto s = c.Prepare("SELECT tenant_id FROM jobs WHERE id = ?").BindAll(job);
  return s.Step() ? s.Text(0) : std::string();
}

absl::Status LeaseLost(const std::string& task) {
  return HttpError(409, "lease-lost",
                   Cat("the lease on task '", task,
                       "' is no longer yours (it expired and was re-queued, or the job ended); "
                       "stop the stage"),
                   "lease_id");
}

}  // namespace

Scheduler::Scheduler(Store& store, const BlobLayout& layout, SchedulerOptions options)
    : store_(store), layout_(layout), options_(std::move(options)) {}

void Scheduler::Touch(const std::vector<std::string>& jobs) {
  std::unique_lock lock(cache_mutex_);
  for (const auto& job : jobs) {
    ++versions_[job];
    status_cache_.erase(job);
  }
}

uint64_t Scheduler::Version(const std::string& job) {
  std::shared_lock lock(cache_mutex_);
  auto it = versions_.find(job);
  return it == versions_.end() ? 0 : it->second;
}

void Scheduler::AddEvent(Conn& c, const std::string& job, const std::string& kind,
                         const std::string& text, int64_t now) {
  c.Prepare("INSERT INTO events (job_id, time_ms, kind, text) VALUES (?, ?, ?, ?)")
      .BindAll(job, now, kind, text)
      .Run();
}

// ---- submit -------------------------------------------------------------------------------------

absl::StatusOr<nlohmann::json> Scheduler::Submit(const std::string& tenant,
                                                 const nlohmann::json& request) {
  if (absl::Status valid = api::ValidateAgainstSchema("job_request", request); !valid.ok()) {
    return HttpError(400, "invalid-job-request", std::string(valid.message()),
                     ProblemFieldOf(valid).value_or(""));
  }
  std::string dataset = request["dataset"].get<std::string>();
  nlohmann::json options = request.value("options", nlohmann::json::object());

  std::vector<const api::StageSpec*> stages;
  if (options.contains("stages")) {
    std::set<std::string> wanted;
    for (size_t i = 0; i < options["stages"].size(); ++i) {
      std::string name = options["stages"][i].get<std::string>();
      const api::StageSpec* spec = api::FindStage(name);
      std::string field = Cat("/options/stages/", i);
      if (spec == nullptr) {
        return HttpError(400, "unknown-stage", Cat("there is no stage '", name, "'"), field);
      }
      if (spec->testing_only && !options_.enable_test_stages) {
        return HttpError(
            400, "unknown-stage",
            Cat("stage '", name, "' exists only when the server runs with --enable-test-stages"),
            field);
      }
      wanted.insert(name);
    }
    for (const auto& spec : api::PipelineStages()) {
      if (wanted.count(std::string(spec.name))) stages.push_back(&spec);
    }
  } else {
    for (const auto& spec : api::PipelineStages()) {
      if (!spec.testing_only) stages.push_back(&spec);
    }
  }
  if (options.contains("testing") && !options_.enable_test_stages) {
    return HttpError(400, "invalid-job-request",
                     "options.testing needs a server started with --enable-test-stages",
                     "/options/testing");
  }

  std::string job = NewId("job_");
  absl::Status written = store_.Write([&](Conn& c) -> absl::Status {
    auto d = c.Prepare("SELECT status FROM datasets WHERE id = ? AND tenant_id = ?")
                 .BindAll(dataset, tenant);
    if (!d.Step()) {
      return HttpError(404, "not-found", Cat("no dataset '", dataset, "'"), "/dataset");
    }
    if (d.Text(0) != "ready") {
      return HttpError(
          409, "dataset-not-ready",
          Cat("dataset '", dataset, "' is still uploading; commit it (POST /v1/datasets/", dataset,
              "/commit) before starting a job"),
          "/dataset");
    }
    if (options_.tenant_max_active_jobs > 0) {
      auto active = c.Prepare(
                         "SELECT count(*) FROM jobs WHERE tenant_id = ? AND status IN "
                         "('accepted', 'running')")
                        .BindAll(tenant);
      int64_t count = active.Step() ? active.Int(0) : 0;
      if (count >= options_.tenant_max_active_jobs) {
        return HttpError(429, "too-many-jobs",
                         Cat("this tenant has ", count,
                             " jobs accepted or running, the most it "
                             "may have at once; submit again when one has finished"),
                         "/dataset");
      }
    }
    int64_t now = Now();
    c.Prepare(
         "INSERT INTO jobs (id, tenant_id, dataset_id, status, options_json, created_ms, "
         "updated_ms) VALUES (?, ?, ?, 'accepted', ?, ?, ?)")
        .BindAll(job, tenant, dataset, options.dump(), now, now)
        .Run();
    int position = 0;
    for (const auto& spec : api::PipelineStages()) {
      ++position;
      if (std::find(stages.begin(), stages.end(), &spec) == stages.end()) continue;
      c.Prepare(
           "INSERT INTO stages (job_id, name, position, status, cost_weight) "
           "VALUES (?, ?, ?, 'waiting', ?)")
          .BindAll(job, std::string(spec.name), position, spec.cost_weight)
          .Run();
    }
    AddEvent(c, job, "state", Cat("job accepted for dataset ", dataset), now);
    QueueReadyStages(c, job, now);
    return absl::OkStatus();
  });
  if (!written.ok()) return written;
  Touch({job});
  return Status(tenant, job);
}

int Scheduler::ManifestImageCount(Conn& c, const std::string& job) {
  auto j = c.Prepare("SELECT dataset_id FROM jobs WHERE id = ?").BindAll(job);
  if (!j.Step()) return 1;
  absl::StatusOr<std::string> text = ReadFileToString(layout_.DatasetFile(j.Text(0), "block.json"));
  if (!text.ok()) return 1;
  nlohmann::json block = nlohmann::json::parse(*text, nullptr, false);
  if (!block.is_object() || !block.contains("images") || !block["images"].is_array()) return 1;
  return std::max<int>(1, static_cast<int>(block["images"].size()));
}

// Stages whose dependencies (those that are part of this job) all succeeded get their tasks.
void Scheduler::QueueReadyStages(Conn& c, const std::string& job, int64_t now) {
  std::map<std::string, std::string> status_of;
  {
    auto s = c.Prepare("SELECT name, status FROM stages WHERE job_id = ?").BindAll(job);
    while (s.Step()) status_of[s.Text(0)] = s.Text(1);
  }
  std::string options_json;
  {
    auto s = c.Prepare("SELECT options_json FROM jobs WHERE id = ?").BindAll(job);
    if (s.Step()) options_json = s.Text(0);
  }
  nlohmann::json options = nlohmann::json::parse(options_json, nullptr, false);
  if (!options.is_object()) options = nlohmann::json::object();
  bool reused_any = false;
  // Reusing a stage can make later stages ready, so repeat until nothing changes.
  for (bool changed = true; changed;) {
    changed = false;
    for (auto& [name, status] : status_of) {
      if (status != "waiting") continue;
      const api::StageSpec* spec = api::FindStage(name);
      bool ready = true;
      if (spec != nullptr) {
        for (std::string_view dep : spec->depends_on) {
          auto it = status_of.find(std::string(dep));
          if (it != status_of.end() && it->second != "successful" && it->second != "skipped") {
            ready = false;
          }
        }
      }
      if (!ready) continue;
      if (spec != nullptr && spec->reusable_per_dataset && ReuseStage(c, job, name, options, now)) {
        status = "successful";
        changed = reused_any = true;
        continue;
      }
      status = "queued";
      int count = TaskCount(name, options, [&] { return ManifestImageCount(c, job); });
      for (int i = 0; i < count; ++i) {
        c.Prepare(
             "INSERT INTO tasks (id, job_id, stage, idx, count, status, not_before_ms) "
             "VALUES (?, ?, ?, ?, ?, 'queued', 0)")
            .BindAll(NewId("task_"), job, name, i, count)
            .Run();
      }
      c.Prepare(
           "UPDATE stages SET status = 'queued', tasks = ?, tasks_done = 0, progress = 0 "
           "WHERE job_id = ? AND name = ?")
          .BindAll(count, job, name)
          .Run();
      AddEvent(c, job, "state",
               Cat("stage ", name, " queued (", count, " task", count == 1 ? "" : "s", ")"), now);
    }
  }
  if (reused_any) FinishJobIfDone(c, job, now);
}

bool Scheduler::ReuseStage(Conn& c, const std::string& job, const std::string& stage,
                           const nlohmann::json& options, int64_t now) {
  if (options.contains("reuse") && options["reuse"] == false) return false;
  const nlohmann::json wanted = options.value(stage, nlohmann::json(nullptr));
  std::string dataset;
  {
    auto d = c.Prepare("SELECT dataset_id FROM jobs WHERE id = ?").BindAll(job);
    if (!d.Step()) return false;
    dataset = d.Text(0);
  }
  // Newest first; the dataset is immutable once ready, so any earlier job saw the same files.
  auto candidates = c.Prepare(
                         "SELECT j.id, j.options_json FROM jobs j JOIN stages s ON s.job_id = j.id "
                         "WHERE j.dataset_id = ? AND j.id != ? AND s.name = ? AND s.status = "
                         "'successful' ORDER BY j.created_ms DESC, j.id DESC LIMIT 50")
                        .BindAll(dataset, job, stage);
  while (candidates.Step()) {
    const std::string source = candidates.Text(0);
    nlohmann::json source_options = nlohmann::json::parse(candidates.Text(1), nullptr, false);
    if (!source_options.is_object()) continue;
    if (source_options.value(stage, nlohmann::json(nullptr)) != wanted) continue;
    // Every file must still be there (an operator may have cleaned the data directory).
    bool complete = true;
    int64_t files = 0;
    {
      auto a = c.Prepare("SELECT blob_path FROM artifacts WHERE job_id = ? AND stage = ?")
                   .BindAll(source, stage);
      while (a.Step()) {
        ++files;
        std::error_code ec;
        if (!std::filesystem::is_regular_file(layout_.Resolve(a.Text(0)), ec)) complete = false;
      }
    }
    if (!complete || files == 0) continue;
    c.Prepare(
         "INSERT OR REPLACE INTO artifacts (job_id, name, stage, sha256, size, blob_path, "
         "created_ms) SELECT ?, name, stage, sha256, size, blob_path, ? FROM artifacts WHERE "
         "job_id = ? AND stage = ?")
        .BindAll(job, now, source, stage)
        .Run();
    const std::string message = Cat("reused from job ", source, " (same dataset and options)");
    c.Prepare(
         "UPDATE stages SET status = 'successful', progress = 1, tasks = 0, tasks_done = 0, "
         "message = ? WHERE job_id = ? AND name = ?")
        .BindAll(message, job, stage)
        .Run();
    AddEvent(c, job, "state", Cat("stage ", stage, " ", message), now);
    return true;
  }
  return false;
}

bool Scheduler::FinishJobIfDone(Conn& c, const std::string& job, int64_t now) {
  auto open = c.Prepare(
                   "SELECT count(*) FROM stages WHERE job_id = ? AND status NOT IN "
                   "('successful', 'skipped')")
                  .BindAll(job);
  if (!open.Step() || open.Int(0) != 0) return false;
  c.Prepare(
       "UPDATE jobs SET status = 'successful', progress = 100, message = '', finished_ms = "
       "?, updated_ms = ? WHERE id = ?")
      .BindAll(now, now, job)
      .Run();
  AddEvent(c, job, "state", "job successful", now);
  return true;
}

// Stage progress = mean task progress; job progress = Σ weight · stage progress / Σ weight.
void Scheduler::RefreshProgress(Conn& c, const std::string& job, int64_t now) {
  c.Prepare(
       "UPDATE stages SET progress = COALESCE((SELECT avg(CASE WHEN t.status = 'done' THEN 1.0 "
       "ELSE t.progress END) FROM tasks t WHERE t.job_id = stages.job_id AND t.stage = "
       "stages.name), 0) WHERE job_id = ? AND status IN ('queued', 'running')")
      .BindAll(job)
      .Run();
  c.Prepare(
       "UPDATE jobs SET progress = COALESCE((SELECT 100.0 * sum(cost_weight * CASE WHEN status IN "
       "('successful', 'skipped') THEN 1.0 ELSE progress END) / sum(cost_weight) FROM stages "
       "WHERE job_id = jobs.id), 0), updated_ms = ? WHERE id = ?")
      .BindAll(now, job)
      .Run();
}

void Scheduler::FailJob(Conn& c, const std::string& job, const std::string& stage,
                        const std::string& message, int64_t now) {
  c.Prepare("UPDATE stages SET status = 'failed', message = ? WHERE job_id = ? AND name = ?")
      .BindAll(message, job, stage)
      .Run();
  c.Prepare(
       "UPDATE stages SET status = 'dismissed' WHERE job_id = ? AND status IN ('queued', "
       "'running')")
      .BindAll(job)
      .Run();
  c.Prepare(
       "UPDATE tasks SET status = 'dismissed' WHERE job_id = ? AND status IN ('queued', "
       "'running')")
      .BindAll(job)
      .Run();
  c.Prepare(
       "UPDATE jobs SET status = 'failed', message = ?, finished_ms = ?, updated_ms = ? "
       "WHERE id = ?")
      .BindAll(Cat("stage ", stage, " failed: ", message), now, now, job)
      .Run();
  AddEvent(c, job, "state", Cat("job failed: stage ", stage, ": ", message), now);
}

// ---- status -------------------------------------------------------------------------------------

absl::StatusOr<nlohmann::json> Scheduler::RenderStatus(Conn& c, const std::string& job) {
  auto s = c.Prepare(
                "SELECT dataset_id, status, progress, message, created_ms, started_ms, "
                "finished_ms, updated_ms, options_json FROM jobs WHERE id = ?")
               .BindAll(job);
  if (!s.Step()) return JobNotFound(job);
  nlohmann::json status = {
      {"jobID", job},
      {"processID", "reconstruct"},
      {"type", "process"},
      {"dataset", s.Text(0)},
      {"status", s.Text(1)},
      {"progress", std::round(std::clamp(s.Real(2), 0.0, 100.0) * 10) / 10},
      {"message", s.Text(3)},
      {"created", Rfc3339(s.Int(4))},
      {"started", Rfc3339OrNull(s.OptInt(5))},
      {"finished", Rfc3339OrNull(s.OptInt(6))},
      {"updated", Rfc3339(s.Int(7))},
      {"options", nlohmann::json::parse(s.Text(8), nullptr, false)},
  };
  nlohmann::json stages = nlohmann::json::array();
  auto st = c.Prepare(
                 "SELECT name, status, progress, tasks, tasks_done, attempts, message FROM stages "
                 "WHERE job_id = ? ORDER BY position")
                .BindAll(job);
  while (st.Step()) {
    std::string stage_status = st.Text(1);
    double progress =
        stage_status == "successful" || stage_status == "skipped" ? 100.0 : st.Real(2) * 100;
    stages.push_back({{"name", st.Text(0)},
                      {"status", stage_status},
                      {"progress", std::round(std::clamp(progress, 0.0, 100.0) * 10) / 10},
                      {"tasks", st.Int(3)},
                      {"tasks_done", st.Int(4)},
                      {"attempts", st.Int(5)},
                      {"message", st.Text(6)}});
  }
  status["stages"] = std::move(stages);
  std::string self = "/jobs/" + job;
  status["links"] = {
      {{"href", self}, {"rel", "self"}, {"type", "application/json"}, {"title", "job status"}},
      {{"href", self + "/results"},
       {"rel", "http://www.opengis.net/def/rel/ogc/1.0/results"},
       {"type", "application/json"},
       {"title", "results"}},
      {{"href", self + "/events"},
       {"rel", "monitor"},
       {"type", "text/event-stream"},
       {"title", "status and log as Server-Sent Events"}},
      {{"href", self + "/log"}, {"rel", "log"}, {"type", "text/plain"}, {"title", "job log"}},
  };
  return status;
}

absl::StatusOr<std::string> Scheduler::StatusText(const std::string& tenant,
                                                  const std::string& job) {
  uint64_t version;
  {
    std::shared_lock lock(cache_mutex_);
    auto it = status_cache_.find(job);
    if (it != status_cache_.end()) {
      if (it->second.tenant != tenant) return JobNotFound(job);
      return it->second.text;
    }
    auto v = versions_.find(job);
    version = v == versions_.end() ? 0 : v->second;
  }
  std::string text;
  std::string owner;
  absl::Status read = store_.Read([&](Conn& c) -> absl::Status {
    owner = JobTenant(c, job);
    if (owner != tenant) return JobNotFound(job);
    auto status = RenderStatus(c, job);
    if (!status.ok()) return status.status();
    text = status->dump();
    return absl::OkStatus();
  });
  if (!read.ok()) return read;
  std::unique_lock lock(cache_mutex_);
  auto v = versions_.find(job);
  // Only a rendering of the newest version may be cached (a change may have committed while we
  // read an older snapshot).
  if ((v == versions_.end() ? 0 : v->second) == version) {
    if (status_cache_.size() > 100000) status_cache_.clear();
    status_cache_[job] = CachedStatus{owner, text};
  }
  return text;
}

absl::StatusOr<nlohmann::json> Scheduler::Status(const std::string& tenant,
                                                 const std::string& job) {
  auto text = StatusText(tenant, job);
  if (!text.ok()) return text.status();
  return nlohmann::json::parse(*text);
}

absl::StatusOr<nlohmann::json> Scheduler::List(const std::string& tenant,
                                               const std::optional<std::string>& status,
                                               int64_t limit, int64_t offset, int64_t* total) {
  static const std::set<std::string> kStatuses = {"accepted", "running", "successful", "failed",
                                                  "dismissed"};
  if (status && !kStatuses.count(*status)) {
    return HttpError(400, "invalid-filter",
                     Cat("status must be one of accepted, running, successful, failed, "
                         "dismissed; got '",
                         *status, "'"),
                     "status");
  }
  nlohmann::json items = nlohmann::json::array();
  absl::Status read = store_.Read([&](Conn& c) -> absl::Status {
    std::string filter = status ? " AND status = ?2" : "";
    auto count = c.Prepare("SELECT count(*) FROM jobs WHERE tenant_id = ?1" + filter);
    count.Bind(1, tenant);
    if (status) count.Bind(2, *status);
    *total = count.Step() ? count.Int(0) : 0;
    auto s = c.Prepare("SELECT id FROM jobs WHERE tenant_id = ?1" + filter +
                       " ORDER BY created_ms DESC, id LIMIT ?3 OFFSET ?4");
    s.Bind(1, tenant);
    if (status) s.Bind(2, *status);
    s.Bind(3, limit).Bind(4, offset);
    std::vector<std::string> ids;
    while (s.Step()) ids.push_back(s.Text(0));
    for (const auto& id : ids) {
      auto one = RenderStatus(c, id);
      if (!one.ok()) return one.status();
      items.push_back(std::move(*one));
    }
    return absl::OkStatus();
  });
  if (!read.ok()) return read;
  return items;
}

// ---- cancel / restart ---------------------------------------------------------------------------

absl::StatusOr<nlohmann::json> Scheduler::Cancel(const std::string& tenant,
                                                 const std::string& job) {
  absl::Status written = store_.Write([&](Conn& c) -> absl::Status {
    auto s =
        c.Prepare("SELECT status FROM jobs WHERE id = ? AND tenant_id = ?").BindAll(job, tenant);
    if (!s.Step()) return JobNotFound(job);
    std::string status = s.Text(0);
    if (IsTerminal(status)) return absl::OkStatus();  // nothing to cancel; answer its status
    int64_t now = Now();
    // Running tasks keep their lease id: the worker's next heartbeat is answered cancel=true.
    c.Prepare(
         "UPDATE tasks SET status = 'dismissed' WHERE job_id = ? AND status IN ('queued', "
         "'running')")
        .BindAll(job)
        .Run();
    c.Prepare(
         "UPDATE stages SET status = 'dismissed' WHERE job_id = ? AND status IN ('waiting', "
         "'queued', 'running')")
        .BindAll(job)
        .Run();
    c.Prepare(
         "UPDATE jobs SET status = 'dismissed', message = 'dismissed by the user', finished_ms = "
         "?, updated_ms = ? WHERE id = ?")
        .BindAll(now, now, job)
        .Run();
    AddEvent(c, job, "state", "job dismissed by the user", now);
    return absl::OkStatus();
  });
  if (!written.ok()) return written;
  Touch({job});
  return Status(tenant, job);
}

absl::StatusOr<nlohmann::json> Scheduler::Restart(const std::string& tenant, const std::string& job,
                                                  const std::optional<std::string>& from_stage) {
  std::vector<std::filesystem::path> obsolete;
  absl::Status written = store_.Write([&](Conn& c) -> absl::Status {
    auto s = c.Prepare("SELECT status, dataset_id FROM jobs WHERE id = ? AND tenant_id = ?")
                 .BindAll(job, tenant);
    if (!s.Step()) return JobNotFound(job);
    std::string status = s.Text(0);
    std::string dataset = s.Text(1);
    if (!IsTerminal(status)) {
      return HttpError(409, "job-active",
                       Cat("job '", job, "' is ", status, "; cancel it (DELETE /jobs/", job,
                           ") or wait until it ends before restarting"),
                       "jobID");
    }
    auto d = c.Prepare("SELECT status FROM datasets WHERE id = ?").BindAll(dataset);
    if (!d.Step()) {
      return HttpError(409, "dataset-gone", Cat("dataset '", dataset, "' of this job was deleted"),
                       "dataset");
    }
    std::vector<std::pair<std::string, int64_t>> stages;  // name, position
    {
      auto st = c.Prepare(
                     "SELECT name, position, status FROM stages WHERE job_id = ? ORDER BY "
                     "position")
                    .BindAll(job);
      while (st.Step()) stages.emplace_back(st.Text(0), st.Int(1));
    }
    if (stages.empty()) return HttpError(409, "conflict", "the job has no stages", "jobID");
    int64_t from_position = stages.front().second;
    std::string from = stages.front().first;
    if (from_stage) {
      auto it = std::find_if(stages.begin(), stages.end(),
                             [&](const auto& p) { return p.first == *from_stage; });
      if (it == stages.end()) {
        return HttpError(400, "unknown-stage",
                         Cat("stage '", *from_stage, "' is not part of job '", job, "'"), "from");
      }
      from_position = it->second;
      from = it->first;
    }
    // Earlier stages must have succeeded: their artifacts are what the restart reuses.
    auto earlier = c.Prepare(
                        "SELECT name FROM stages WHERE job_id = ? AND position < ? AND status NOT "
                        "IN ('successful', 'skipped') ORDER BY position LIMIT 1")
                       .BindAll(job, from_position);
    if (earlier.Step()) {
      return HttpError(409, "stage-not-successful",
                       Cat("stage '", earlier.Text(0),
                           "' did not succeed, so its artifacts "
                           "cannot be reused; restart from it instead"),
                       "from");
    }
    {
      auto a = c.Prepare(
                    "SELECT blob_path FROM artifacts WHERE job_id = ? AND stage IN (SELECT name "
                    "FROM stages WHERE job_id = ? AND position >= ?)")
                   .BindAll(job, job, from_position);
      while (a.Step()) obsolete.emplace_back(a.Text(0));
    }
    c.Prepare(
         "DELETE FROM artifacts WHERE job_id = ? AND stage IN (SELECT name FROM stages WHERE "
         "job_id = ? AND position >= ?)")
        .BindAll(job, job, from_position)
        .Run();
    c.Prepare(
         "DELETE FROM tasks WHERE job_id = ? AND stage IN (SELECT name FROM stages WHERE job_id "
         "= ? AND position >= ?)")
        .BindAll(job, job, from_position)
        .Run();
    c.Prepare(
         "UPDATE stages SET status = 'waiting', progress = 0, tasks = 0, tasks_done = 0, "
         "attempts = 0, message = '' WHERE job_id = ? AND position >= ?")
        .BindAll(job, from_position)
        .Run();
    int64_t now = Now();
    c.Prepare(
         "UPDATE jobs SET status = 'accepted', message = '', finished_ms = NULL, updated_ms = ? "
         "WHERE id = ?")
        .BindAll(now, job)
        .Run();
    AddEvent(c, job, "state", Cat("job restarted from stage ", from), now);
    QueueReadyStages(c, job, now);
    RefreshProgress(c, job, now);
    return absl::OkStatus();
  });
  if (!written.ok()) return written;
  // The rows are gone; remove the files no other job shares (reused stages share them).
  for (const auto& path : obsolete) {
    bool shared = true;  // when in doubt, keep the file
    absl::Status read = store_.Read([&](Conn& c) -> absl::Status {
      shared =
          c.Prepare("SELECT 1 FROM artifacts WHERE blob_path = ? LIMIT 1").BindAll(path).Step();
      return absl::OkStatus();
    });
    if (!read.ok() || shared) continue;
    std::error_code ec;
    std::filesystem::remove(layout_.Resolve(path), ec);
  }
  Touch({job});
  return Status(tenant, job);
}

// ---- results ------------------------------------------------------------------------------------

absl::StatusOr<nlohmann::json> Scheduler::Results(const std::string& tenant,
                                                  const std::string& job) {
  nlohmann::json artifacts = nlohmann::json::array();
  absl::Status read = store_.Read([&](Conn& c) -> absl::Status {
    if (JobTenant(c, job) != tenant) return JobNotFound(job);
    auto s =
        c.Prepare("SELECT name, size, sha256, stage FROM artifacts WHERE job_id = ? ORDER BY name")
            .BindAll(job);
    while (s.Step()) {
      std::string name = s.Text(0);
      artifacts.push_back({{"name", name},
                           {"href", Cat("/jobs/", job, "/artifacts/", api::EncodeUrlPath(name))},
                           {"type", ArtifactMediaType(name)},
                           {"size", s.Int(1)},
                           {"sha256", s.Text(2)},
                           {"stage", s.Text(3)}});
    }
    return absl::OkStatus();
  });
  if (!read.ok()) return read;
  return nlohmann::json{{"artifacts", artifacts}};
}

absl::StatusOr<BlobRef> Scheduler::Artifact(const std::string& tenant, const std::string& job,
                                            const std::string& name) {
  BlobRef ref;
  absl::Status read = store_.Read([&](Conn& c) -> absl::Status {
    if (JobTenant(c, job) != tenant) return JobNotFound(job);
    auto s =
        c.Prepare("SELECT blob_path, size, sha256 FROM artifacts WHERE job_id = ? AND name = ?")
            .BindAll(job, name);
    if (!s.Step()) {
      return HttpError(404, "not-found", Cat("job '", job, "' has no artifact '", name, "'"), name);
    }
    ref.path = layout_.Resolve(s.Text(0));
    ref.size = s.Int(1);
    ref.sha256 = s.Text(2);
    return absl::OkStatus();
  });
  if (!read.ok()) return read;
  return ref;
}

absl::StatusOr<std::vector<LogLine>> Scheduler::LogSince(const std::string& tenant,
                                                         const std::string& job, int64_t after_id) {
  std::vector<LogLine> lines;
  absl::Status read = store_.Read([&](Conn& c) -> absl::Status {
    if (JobTenant(c, job) != tenant) return JobNotFound(job);
    auto s = c.Prepare(
                  "SELECT id, time_ms, kind, text FROM events WHERE job_id = ? AND id > ? ORDER "
                  "BY id LIMIT 10000")
                 .BindAll(job, after_id);
    while (s.Step()) {
      lines.push_back(
          {s.Int(0), Cat(Rfc3339(s.Int(1)), s.Text(2) == "state" ? " [server] " : " ", s.Text(3))});
    }
    return absl::OkStatus();
  });
  if (!read.ok()) return read;
  return lines;
}

// ---- worker side --------------------------------------------------------------------------------

absl::StatusOr<std::optional<nlohmann::json>> Scheduler::Lease(const nlohmann::json& request) {
  if (!request.is_object()) {
    return HttpError(400, "invalid-lease-request", "the body must be a JSON object", "");
  }
  if (!request.contains("worker") || !request["worker"].is_string()) {
    return HttpError(400, "invalid-lease-request", "\"worker\" (host:pid) is required", "/worker");
  }
  std::string worker = request["worker"].get<std::string>();
  std::optional<std::set<std::string>> stage_filter;
  if (request.contains("stages")) {
    if (!request["stages"].is_array()) {
      return HttpError(400, "invalid-lease-request", "\"stages\" must be an array of names",
                       "/stages");
    }
    stage_filter.emplace();
    for (const auto& s : request["stages"]) {
      if (s.is_string()) stage_filter->insert(s.get<std::string>());
    }
  }
  if (absl::Status reaped = ReapExpiredLeases(); !reaped.ok()) return reaped;

  std::optional<nlohmann::json> task_json;
  std::string job_touched;
  absl::Status written = store_.Write([&](Conn& c) -> absl::Status {
    int64_t now = Now();
    std::string task_id;
    {
      auto s = c.Prepare(
                    "SELECT t.id, t.stage FROM tasks t JOIN jobs j ON j.id = t.job_id WHERE "
                    "t.status = 'queued' AND t.not_before_ms <= ? AND j.status IN ('accepted', "
                    "'running') ORDER BY j.created_ms, t.rowid LIMIT 200")
                   .BindAll(now);
      while (s.Step()) {
        if (stage_filter && !stage_filter->count(s.Text(1))) continue;
        task_id = s.Text(0);
        break;
      }
    }
    if (task_id.empty()) return absl::OkStatus();
    TaskRow task = LoadTask(c, task_id);
    std::string lease_id = RandomHex(12);
    int64_t attempt = task.attempt + 1;
    int64_t expires = now + options_.lease_seconds * 1000LL;
    c.Prepare(
         "UPDATE tasks SET status = 'running', attempt = ?, lease_id = ?, lease_expires_ms = ?, "
         "worker = ?, message = '' WHERE id = ?")
        .BindAll(attempt, lease_id, expires, worker, task_id)
        .Run();
    c.Prepare(
         "INSERT INTO attempts (task_id, attempt, lease_id, worker, started_ms) VALUES (?, ?, ?, "
         "?, ?)")
        .BindAll(task_id, attempt, lease_id, worker, now)
        .Run();
    c.Prepare(
         "UPDATE stages SET status = 'running', attempts = attempts + 1 WHERE job_id = ? AND name "
         "= ?")
        .BindAll(task.job, task.stage)
        .Run();
    c.Prepare(
         "UPDATE jobs SET status = 'running', started_ms = COALESCE(started_ms, ?), updated_ms = "
         "? WHERE id = ?")
        .BindAll(now, now, task.job)
        .Run();
    AddEvent(c, task.job, "state",
             Cat("task ", task.stage, "#", task.index, " leased by ", worker, " (attempt ", attempt,
                 ")"),
             now);

    std::string dataset, options_json;
    {
      auto j =
          c.Prepare("SELECT dataset_id, options_json FROM jobs WHERE id = ?").BindAll(task.job);
      if (j.Step()) {
        dataset = j.Text(0);
        options_json = j.Text(1);
      }
    }
    std::string base = Cat("/v1/worker/tasks/", task_id, "/inputs/");
    nlohmann::json inputs = nlohmann::json::array();
    {
      auto f = c.Prepare(
                    "SELECT path, sha256, size FROM files WHERE dataset_id = ? AND complete = 1 "
                    "ORDER BY path")
                   .BindAll(dataset);
      while (f.Step()) {
        std::string name = "dataset/" + f.Text(0);
        inputs.push_back({{"name", name},
                          {"href", base + api::EncodeUrlPath(name)},
                          {"path", layout_.StoredPath(layout_.DatasetFile(dataset, f.Text(0)))},
                          {"sha256", f.Text(1)},
                          {"size", f.Int(2)}});
      }
    }
    {
      // Only the artifacts of the stages this one reads (api/pipeline.h depends_on): a mesh
      // task need not download every depth map and features file of the job.
      const api::StageSpec* spec = api::FindStage(task.stage);
      std::set<std::string> wanted;
      if (spec != nullptr) {
        for (std::string_view dep : spec->depends_on) wanted.insert(std::string(dep));
      }
      auto a = c.Prepare(
                    "SELECT name, sha256, size, stage, blob_path FROM artifacts WHERE job_id = ? "
                    "ORDER BY name")
                   .BindAll(task.job);
      while (a.Step()) {
        if (spec != nullptr && !wanted.count(a.Text(3))) continue;
        std::string name = "artifacts/" + a.Text(0);
        inputs.push_back({{"name", name},
                          {"href", base + api::EncodeUrlPath(name)},
                          {"path", layout_.StoredPath(layout_.Resolve(a.Text(4)))},
                          {"sha256", a.Text(1)},
                          {"size", a.Int(2)}});
      }
    }
    nlohmann::json options = nlohmann::json::parse(options_json, nullptr, false);
    task_json = nlohmann::json{
        {"id", task_id},
        {"job_id", task.job},
        {"stage", task.stage},
        {"index", task.index},
        {"count", task.count},
        {"attempt", attempt},
        {"lease_id", lease_id},
        {"lease_expires", Rfc3339(expires)},
        {"heartbeat_interval_s", std::max(1, options_.lease_seconds / 3)},
        {"options", options.is_object() ? options : nlohmann::json::object()},
        {"inputs", inputs},
        // For workers that mount the data directory (shared storage): inputs[].path and this
        // folder are relative to it. Workers without the mount ignore both and use HTTP.
        {"placed_dir", layout_.StoredPath(layout_.PlacedDir(task.job, task_id, lease_id))},
    };
    job_touched = task.job;
    RefreshProgress(c, task.job, now);
    return absl::OkStatus();
  });
  if (!written.ok()) return written;
  if (!job_touched.empty()) Touch({job_touched});
  return task_json;
}

absl::StatusOr<nlohmann::json> Scheduler::Heartbeat(const std::string& task,
                                                    const nlohmann::json& body) {
  if (!body.is_object() || !body.contains("lease_id") || !body["lease_id"].is_string()) {
    return HttpError(400, "invalid-heartbeat", "\"lease_id\" is required", "/lease_id");
  }
  std::string lease_id = body["lease_id"].get<std::string>();
  double progress = 0;
  if (body.contains("progress")) {
    if (!body["progress"].is_number()) {
      return HttpError(400, "invalid-heartbeat", "\"progress\" must be a number from 0 to 1",
                       "/progress");
    }
    progress = body["progress"].get<double>();
    if (!std::isfinite(progress)) progress = 0;
    progress = std::clamp(progress, 0.0, 1.0);
  }
  std::string message = body.contains("message") && body["message"].is_string()
                            ? body["message"].get<std::string>()
                            : std::string();
  nlohmann::json answer;
  std::string job;
  absl::Status written = store_.Write([&](Conn& c) -> absl::Status {
    TaskRow row = LoadTask(c, task);
    if (!row.found) return HttpError(404, "not-found", Cat("no task '", task, "'"), "task");
    if (row.lease_id != lease_id) return LeaseLost(task);
    if (row.status == "dismissed") {
      answer = {{"cancel", true}, {"lease_expires", Rfc3339OrNull(row.lease_expires)}};
      return absl::OkStatus();
    }
    if (row.status != "running") return LeaseLost(task);
    int64_t now = Now();
    int64_t expires = now + options_.lease_seconds * 1000LL;
    c.Prepare(
         "UPDATE tasks SET lease_expires_ms = ?, progress = max(progress, ?), message = ? WHERE "
         "id = ?")
        .BindAll(expires, progress, message, task)
        .Run();
    if (body.contains("log") && body["log"].is_array()) {
      size_t n = 0;
      for (const auto& line : body["log"]) {
        if (!line.is_string() || ++n > 1000) continue;
        std::string text = line.get<std::string>();
        if (text.size() > 4000) text.resize(4000);
        AddEvent(c, row.job, "log", Cat(row.stage, "#", row.index, ": ", text), now);
      }
    }
    RefreshProgress(c, row.job, now);
    job = row.job;
    answer = {{"cancel", false}, {"lease_expires", Rfc3339(expires)}};
    return absl::OkStatus();
  });
  if (!written.ok()) return written;
  if (!job.empty()) Touch({job});
  return answer;
}

absl::StatusOr<BlobRef> Scheduler::Input(const std::string& task, const std::string& lease_id,
                                         const std::string& name) {
  BlobRef ref;
  absl::Status read = store_.Read([&](Conn& c) -> absl::Status {
    TaskRow row = LoadTask(c, task);
    if (!row.found) return HttpError(404, "not-found", Cat("no task '", task, "'"), "task");
    if (row.lease_id != lease_id || row.status != "running") return LeaseLost(task);
    if (name.rfind("dataset/", 0) == 0) {
      std::string path = name.substr(8);
      auto s = c.Prepare(
                    "SELECT f.dataset_id, f.sha256, f.size FROM files f JOIN jobs j ON "
                    "j.dataset_id = f.dataset_id WHERE j.id = ? AND f.path = ? AND f.complete = 1")
                   .BindAll(row.job, path);
      if (!s.Step()) return HttpError(404, "not-found", Cat("no input '", name, "'"), name);
      if (!CheckSafeRelativePath(path).ok()) {
        return HttpError(400, "invalid-path", "bad input name", name);
      }
      ref.path = layout_.DatasetFile(s.Text(0), path);
      ref.sha256 = s.Text(1);
      ref.size = s.Int(2);
      return absl::OkStatus();
    }
    if (name.rfind("artifacts/", 0) == 0) {
      auto s =
          c.Prepare("SELECT blob_path, sha256, size FROM artifacts WHERE job_id = ? AND name = ?")
              .BindAll(row.job, name.substr(10));
      if (!s.Step()) return HttpError(404, "not-found", Cat("no input '", name, "'"), name);
      ref.path = layout_.Resolve(s.Text(0));
      ref.sha256 = s.Text(1);
      ref.size = s.Int(2);
      return absl::OkStatus();
    }
    return HttpError(404, "not-found",
                     Cat("input names start with dataset/ or artifacts/; got '", name, "'"), name);
  });
  if (!read.ok()) return read;
  return ref;
}

absl::StatusOr<std::filesystem::path> Scheduler::StagingPath(const std::string& task,
                                                             const std::string& lease_id,
                                                             const std::string& name,
                                                             std::string* job) {
  if (absl::Status safe = CheckSafeRelativePath(name); !safe.ok()) {
    return HttpError(400, "invalid-path", Cat("output name: ", safe.message()), name);
  }
  std::filesystem::path path;
  absl::Status read = store_.Read([&](Conn& c) -> absl::Status {
    TaskRow row = LoadTask(c, task);
    if (!row.found) return HttpError(404, "not-found", Cat("no task '", task, "'"), "task");
    if (row.lease_id != lease_id || row.status != "running") return LeaseLost(task);
    path = layout_.Staging(row.job, task, lease_id, name);
    if (job != nullptr) *job = row.job;
    return absl::OkStatus();
  });
  if (!read.ok()) return read;
  return path;
}

absl::Status Scheduler::RecordOutput(const std::string& task, const std::string& lease_id,
                                     const std::string& name, const std::string& sha256,
                                     int64_t size, const std::filesystem::path& staged) {
  return store_.Write([&](Conn& c) -> absl::Status {
    TaskRow row = LoadTask(c, task);
    if (!row.found || row.lease_id != lease_id || row.status != "running") return LeaseLost(task);
    c.Prepare(
         "INSERT OR REPLACE INTO task_outputs (task_id, lease_id, name, sha256, size, blob_path) "
         "VALUES (?, ?, ?, ?, ?, ?)")
        .BindAll(task, lease_id, name, sha256, size, layout_.StoredPath(staged))
        .Run();
    return absl::OkStatus();
  });
}

absl::StatusOr<nlohmann::json> Scheduler::Place(const std::string& task,
                                                const nlohmann::json& body) {
  auto text_field = [&](const char* key) -> std::optional<std::string> {
    if (!body.is_object() || !body.contains(key) || !body[key].is_string()) return std::nullopt;
    return body[key].get<std::string>();
  };
  auto lease_id = text_field("lease_id"), name = text_field("name"), file = text_field("file"),
       claimed_sha = text_field("sha256");
  if (!lease_id) return HttpError(400, "invalid-placed", "\"lease_id\" is required", "/lease_id");
  if (!name) return HttpError(400, "invalid-placed", "\"name\" is required", "/name");
  if (!file) return HttpError(400, "invalid-placed", "\"file\" is required", "/file");
  // One plain file name inside the lease's placed_dir: nothing else of the data directory can be
  // named, whatever the worker sends.
  if (file->empty() || *file == "." || *file == ".." ||
      file->find_first_of(std::string_view("/\\\0", 3)) != std::string::npos) {
    return HttpError(400, "invalid-path", "\"file\" must be a plain file name in placed_dir",
                     "/file");
  }
  if (claimed_sha) {
    std::transform(claimed_sha->begin(), claimed_sha->end(), claimed_sha->begin(), ::tolower);
    if (!IsSha256Hex(*claimed_sha)) {
      return HttpError(400, "invalid-sha256", "\"sha256\" must be 64 hex digits", "/sha256");
    }
  }
  std::string job;
  auto staged = StagingPath(task, *lease_id, *name, &job);  // checks the name and the lease
  if (!staged.ok()) return staged.status();
  const std::filesystem::path placed = layout_.PlacedDir(job, task, *lease_id) / *file;
  std::error_code ec;
  const auto status = std::filesystem::symlink_status(placed, ec);
  if (ec || !std::filesystem::is_regular_file(status)) {
    return HttpError(422, "output-missing",
                     Cat("output '", *name, "': no regular file '", *file,
                         "' in the lease's placed_dir"),
                     "/file");
  }
  // Hashed on this thread, as an upload is hashed while it streams in.
  auto sha = Sha256OfFile(placed);
  if (!sha.ok()) return sha.status();
  const int64_t size = static_cast<int64_t>(std::filesystem::file_size(placed, ec));
  if (ec) return FileError("reading", placed, ec.value());
  if (claimed_sha && *claimed_sha != *sha) {
    std::filesystem::remove(placed, ec);
    return HttpError(422, "sha256-mismatch",
                     Cat("output '", *name, "' has sha256 ", *sha, " but the worker says ",
                         *claimed_sha),
                     "/sha256");
  }
  if (body.contains("size") && body["size"].is_number_integer() &&
      body["size"].get<int64_t>() != size) {
    std::filesystem::remove(placed, ec);
    return HttpError(422, "size-mismatch",
                     Cat("output '", *name, "' has ", size, " bytes, not ",
                         body["size"].get<int64_t>()),
                     "/size");
  }
  if (absl::Status moved = DurableRename(placed, *staged); !moved.ok()) return moved;
  if (absl::Status recorded = RecordOutput(task, *lease_id, *name, *sha, size, *staged);
      !recorded.ok()) {
    return recorded;
  }
  return nlohmann::json{{"name", *name}, {"sha256", *sha}, {"size", size}};
}

absl::StatusOr<nlohmann::json> Scheduler::Complete(const std::string& task,
                                                   const nlohmann::json& body) {
  if (!body.is_object() || !body.contains("lease_id") || !body["lease_id"].is_string()) {
    return HttpError(400, "invalid-complete", "\"lease_id\" is required", "/lease_id");
  }
  std::string lease_id = body["lease_id"].get<std::string>();
  nlohmann::json outputs = body.value("outputs", nlohmann::json::array());
  if (!outputs.is_array()) {
    return HttpError(400, "invalid-complete", "\"outputs\" must be an array", "/outputs");
  }
  struct Move {
    std::string name, sha256;
    int64_t size;
    std::filesystem::path from, to;
  };
  std::vector<Move> moves;
  bool already_done = false;
  // Phase 1 (read): the lease is current and every listed output was uploaded as listed.
  absl::Status checked = store_.Read([&](Conn& c) -> absl::Status {
    TaskRow row = LoadTask(c, task);
    if (!row.found) return HttpError(404, "not-found", Cat("no task '", task, "'"), "task");
    if (row.lease_id == lease_id && row.status == "done") {
      already_done = true;  // a retried complete whose answer was lost
      return absl::OkStatus();
    }
    if (row.lease_id != lease_id || row.status != "running") return LeaseLost(task);
    for (size_t i = 0; i < outputs.size(); ++i) {
      const auto& o = outputs[i];
      std::string field = Cat("/outputs/", i);
      if (!o.is_object() || !o.contains("name") || !o["name"].is_string() ||
          !o.contains("sha256") || !o["sha256"].is_string()) {
        return HttpError(400, "invalid-complete", "each output needs \"name\" and \"sha256\"",
                         field);
      }
      std::string name = o["name"].get<std::string>();
      if (absl::Status safe = CheckSafeRelativePath(name); !safe.ok()) {
        return HttpError(400, "invalid-path", Cat("output name: ", safe.message()), field);
      }
      auto s = c.Prepare(
                    "SELECT sha256, size, blob_path FROM task_outputs WHERE task_id = ? AND "
                    "lease_id = ? AND name = ?")
                   .BindAll(task, lease_id, name);
      if (!s.Step()) {
        return HttpError(422, "output-missing",
                         Cat("output '", name, "' was not uploaded under this lease"), field);
      }
      std::string sha = s.Text(0);
      if (sha != o["sha256"].get<std::string>()) {
        return HttpError(422, "sha256-mismatch",
                         Cat("output '", name, "' was uploaded with sha256 ", sha,
                             ", not the listed ", o["sha256"].get<std::string>()),
                         field);
      }
      if (o.contains("size") && o["size"].is_number_integer() &&
          o["size"].get<int64_t>() != s.Int(1)) {
        return HttpError(422, "size-mismatch",
                         Cat("output '", name, "' was uploaded with ", s.Int(1), " bytes"), field);
      }
      moves.push_back(
          {name, sha, s.Int(1), layout_.Resolve(s.Text(2)), layout_.Artifact(row.job, name)});
    }
    return absl::OkStatus();
  });
  if (!checked.ok()) return checked;
  if (already_done) return nlohmann::json{{"ok", true}};
  // Phase 2: the files reach their artifact names durably before any row points at them.
  for (const auto& m : moves) {
    if (std::filesystem::exists(m.from)) {
      if (absl::Status moved = DurableRename(m.from, m.to); !moved.ok()) return moved;
    } else if (!std::filesystem::exists(m.to)) {
      return HttpError(422, "output-missing", Cat("output '", m.name, "' is gone"), m.name);
    }
  }
  std::string summary = body.value("summary", nlohmann::json::object()).dump();
  std::string job;
  absl::Status written = store_.Write([&](Conn& c) -> absl::Status {
    TaskRow row = LoadTask(c, task);
    if (!row.found || row.lease_id != lease_id || row.status != "running") return LeaseLost(task);
    int64_t now = Now();
    job = row.job;
    for (const auto& m : moves) {
      c.Prepare(
           "INSERT OR REPLACE INTO artifacts (job_id, name, stage, sha256, size, blob_path, "
           "created_ms) VALUES (?, ?, ?, ?, ?, ?, ?)")
          .BindAll(row.job, m.name, row.stage, m.sha256, m.size, layout_.StoredPath(m.to), now)
          .Run();
    }
    c.Prepare("DELETE FROM task_outputs WHERE task_id = ?").BindAll(task).Run();
    c.Prepare(
         "UPDATE tasks SET status = 'done', progress = 1, summary_json = ?, lease_expires_ms = "
         "NULL WHERE id = ?")
        .BindAll(summary, task)
        .Run();
    c.Prepare(
         "UPDATE attempts SET finished_ms = ?, outcome = 'done' WHERE task_id = ? AND lease_id = ?")
        .BindAll(now, task, lease_id)
        .Run();
    c.Prepare("UPDATE stages SET tasks_done = tasks_done + 1 WHERE job_id = ? AND name = ?")
        .BindAll(row.job, row.stage)
        .Run();
    AddEvent(c, row.job, "state", Cat("task ", row.stage, "#", row.index, " done"), now);
    auto left = c.Prepare(
                     "SELECT count(*) FROM tasks WHERE job_id = ? AND stage = ? AND status != "
                     "'done'")
                    .BindAll(row.job, row.stage);
    int64_t remaining = left.Step() ? left.Int(0) : 1;
    if (remaining == 0) {
      c.Prepare(
           "UPDATE stages SET status = 'successful', progress = 1, message = '' WHERE job_id = ? "
           "AND name = ?")
          .BindAll(row.job, row.stage)
          .Run();
      AddEvent(c, row.job, "state", Cat("stage ", row.stage, " successful"), now);
      QueueReadyStages(c, row.job, now);
      FinishJobIfDone(c, row.job, now);
    }
    RefreshProgress(c, row.job, now);
    return absl::OkStatus();
  });
  if (!written.ok()) return written;
  Touch({job});
  return nlohmann::json{{"ok", true}};
}

void Scheduler::AttemptFailed(Conn& c, const std::string& task, const std::string& message,
                              bool retryable, const char* outcome, int64_t now,
                              std::vector<std::string>& touched) {
  TaskRow row = LoadTask(c, task);
  c.Prepare(
       "UPDATE attempts SET finished_ms = ?, outcome = ?, message = ? WHERE task_id = ? AND "
       "lease_id = ?")
      .BindAll(now, outcome, message, task, row.lease_id)
      .Run();
  c.Prepare("UPDATE stages SET message = ? WHERE job_id = ? AND name = ?")
      .BindAll(message, row.job, row.stage)
      .Run();
  touched.push_back(row.job);
  if (retryable && row.attempt < options_.max_attempts) {
    int64_t backoff_s = std::min<int64_t>(int64_t{1} << std::min<int64_t>(row.attempt, 20),
                                          options_.backoff_cap_seconds);
    c.Prepare(
         "UPDATE tasks SET status = 'queued', lease_id = NULL, lease_expires_ms = NULL, worker = "
         "NULL, not_before_ms = ?, message = ?, progress = 0 WHERE id = ?")
        .BindAll(now + backoff_s * 1000, message, task)
        .Run();
    AddEvent(c, row.job, "state",
             Cat("task ", row.stage, "#", row.index, " attempt ", row.attempt, " ", outcome, ": ",
                 message, "; retrying in ", backoff_s, " s"),
             now);
    RefreshProgress(c, row.job, now);
    return;
  }
  c.Prepare("UPDATE tasks SET status = 'failed', lease_expires_ms = NULL, message = ? WHERE id = ?")
      .BindAll(message, task)
      .Run();
  AddEvent(c, row.job, "state",
           Cat("task ", row.stage, "#", row.index, " attempt ", row.attempt, " ", outcome, ": ",
               message, retryable ? "; no attempts left" : "; not retryable"),
           now);
  FailJob(c, row.job, row.stage, message, now);
  RefreshProgress(c, row.job, now);
}

absl::StatusOr<nlohmann::json> Scheduler::Fail(const std::string& task,
                                               const nlohmann::json& body) {
  if (!body.is_object() || !body.contains("lease_id") || !body["lease_id"].is_string()) {
    return HttpError(400, "invalid-fail", "\"lease_id\" is required", "/lease_id");
  }
  std::string lease_id = body["lease_id"].get<std::string>();
  std::string message = body.contains("message") && body["message"].is_string()
                            ? body["message"].get<std::string>()
                            : std::string("the stage failed without a message");
  if (message.size() > 4000) message.resize(4000);
  bool retryable = body.contains("retryable") && body["retryable"].is_boolean()
                       ? body["retryable"].get<bool>()
                       : true;
  std::vector<std::string> touched;
  absl::Status written = store_.Write([&](Conn& c) -> absl::Status {
    TaskRow row = LoadTask(c, task);
    if (!row.found) return HttpError(404, "not-found", Cat("no task '", task, "'"), "task");
    if (row.lease_id != lease_id) return LeaseLost(task);
    if (row.status == "dismissed" || row.status == "failed") return absl::OkStatus();
    if (row.status != "running") return LeaseLost(task);
    AttemptFailed(c, task, message, retryable, "failed", Now(), touched);
    return absl::OkStatus();
  });
  if (!written.ok()) return written;
  Touch(touched);
  return nlohmann::json{{"ok", true}};
}

absl::Status Scheduler::ReapExpiredLeases() {
  int64_t now = Now();
  bool any = false;
  absl::Status read = store_.Read([&](Conn& c) {
    auto s =
        c.Prepare("SELECT 1 FROM tasks WHERE status = 'running' AND lease_expires_ms < ? LIMIT 1")
            .BindAll(now);
    any = s.Step();
    return absl::OkStatus();
  });
  if (!read.ok() || !any) return read;
  std::vector<std::string> touched;
  absl::Status written = store_.Write([&](Conn& c) -> absl::Status {
    touched.clear();
    std::vector<std::string> expired;
    {
      auto s = c.Prepare("SELECT id FROM tasks WHERE status = 'running' AND lease_expires_ms < ?")
                   .BindAll(now);
      while (s.Step()) expired.push_back(s.Text(0));
    }
    for (const auto& task : expired) {
      AttemptFailed(c, task, "the lease expired (the worker stopped heartbeating)", true, "expired",
                    now, touched);
    }
    return absl::OkStatus();
  });
  if (!written.ok()) return written;
  Touch(touched);
  return absl::OkStatus();
}

absl::StatusOr<Scheduler::Gauges> Scheduler::ReadGauges() {
  Gauges gauges;
  absl::Status read = store_.Read([&](Conn& c) {
    auto q = c.Prepare(
        "SELECT count(*) FROM tasks t JOIN jobs j ON j.id = t.job_id WHERE t.status = 'queued' "
        "AND j.status IN ('accepted', 'running')");
    if (q.Step()) gauges.queue_depth = q.Int(0);
    auto l = c.Prepare("SELECT count(*) FROM tasks WHERE status = 'running'");
    if (l.Step()) gauges.leases_active = l.Int(0);
    for (const char* status : {"accepted", "running", "successful", "failed", "dismissed"}) {
      gauges.jobs_by_status[status] = 0;
    }
    auto j = c.Prepare("SELECT status, count(*) FROM jobs GROUP BY status");
    while (j.Step()) gauges.jobs_by_status[j.Text(0)] = j.Int(1);
    return absl::OkStatus();
  });
  if (!read.ok()) return read;
  return gauges;
}

}  // namespace citymesh::server
