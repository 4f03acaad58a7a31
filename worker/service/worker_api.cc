#include "worker/service/worker_api.h"

#include "absl/strings/str_cat.h"
#include "api/http_client.h"

namespace citymesh::service {
namespace {

std::string TaskTarget(const core::Task& task, std::string_view what) {
  return absl::StrCat("/v1/worker/tasks/", api::EncodeUrlPath(task.id), "/",
                      absl::string_view(what.data(), what.size()));
}

// A short description of a non-2xx answer: the problem's detail when there is one.
std::string DescribeAnswer(const api::HttpResponse& response) {
  std::string text = absl::StrCat("HTTP ", response.status);
  nlohmann::json body = nlohmann::json::parse(response.body, nullptr, false);
  if (body.is_object() && body.contains("detail") && body["detail"].is_string()) {
    absl::StrAppend(&text, ": ", body["detail"].get<std::string>());
  } else if (!response.body.empty()) {
    absl::StrAppend(&text, ": ", response.body.substr(0, 200));
  }
  return text;
}

absl::Status StatusOfAnswer(std::string_view call, const api::HttpResponse& response) {
  if (response.status >= 200 && response.status < 300) return absl::OkStatus();
  std::string message =
      absl::StrCat(absl::string_view(call.data(), call.size()), ": ", DescribeAnswer(response));
  if (response.status == 409) return absl::AbortedError(message);
  if (response.status >= 500) return absl::UnavailableError(message);
  if (response.status == 401 || response.status == 403) {
    return absl::PermissionDeniedError(message);
  }
  if (response.status == 404) return absl::NotFoundError(message);
  return absl::FailedPreconditionError(message);
}

}  // namespace

bool IsTransient(const absl::Status& status) {
  return status.code() == absl::StatusCode::kUnavailable ||
         status.code() == absl::StatusCode::kDeadlineExceeded;
}

HttpWorkerApi::HttpWorkerApi(std::string server_url, std::string token)
    : client_(std::move(server_url), std::move(token)) {}

absl::StatusOr<api::HttpResponse> HttpWorkerApi::PostJson(const std::string& target,
                                                          const nlohmann::json& body) {
  return client_.Request("POST", target, body.dump());
}

absl::StatusOr<std::optional<core::Task>> HttpWorkerApi::Lease(const LeaseRequest& request) {
  nlohmann::json body = {{"worker", request.worker}, {"slots", request.slots}};
  if (request.memory_bytes > 0) body["memory_bytes"] = request.memory_bytes;
  absl::StatusOr<api::HttpResponse> response = PostJson("/v1/worker/lease", body);
  if (!response.ok()) return response.status();
  if (response->status == 204) return std::nullopt;
  if (absl::Status s = StatusOfAnswer("lease", *response); !s.ok()) return s;
  nlohmann::json answer = nlohmann::json::parse(response->body, nullptr, false);
  if (!answer.is_object() || !answer.contains("task")) {
    return absl::InternalError("lease: answer without \"task\"");
  }
  absl::StatusOr<core::Task> task = core::TaskFromJson(answer["task"]);
  if (!task.ok()) return task.status();
  return std::optional<core::Task>(std::move(*task));
}

absl::StatusOr<HeartbeatAnswer> HttpWorkerApi::Heartbeat(const core::Task& task,
                                                         const HeartbeatRequest& request) {
  nlohmann::json body = {{"lease_id", task.lease_id},
                         {"progress", request.progress},
                         {"message", request.message},
                         {"log", request.log}};
  absl::StatusOr<api::HttpResponse> response =
      client_.Request("POST", TaskTarget(task, "heartbeat"),
                      body.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace));
  if (!response.ok()) return response.status();
  HeartbeatAnswer answer;
  if (response->status == 409) {
    answer.lease_lost = true;
    return answer;
  }
  if (absl::Status s = StatusOfAnswer("heartbeat", *response); !s.ok()) return s;
  nlohmann::json json = nlohmann::json::parse(response->body, nullptr, false);
  if (json.is_object() && json.contains("cancel") && json["cancel"].is_boolean()) {
    answer.cancel = json["cancel"].get<bool>();
  }
  return answer;
}

absl::Status HttpWorkerApi::Download(const core::Task& task, const core::TaskInput& input,
                                     const std::filesystem::path& destination) {
  absl::StatusOr<api::HttpResponse> response =
      client_.GetToFile(input.href, destination, {{"X-Lease-Id", task.lease_id}});
  if (!response.ok()) return response.status();
  return StatusOfAnswer(absl::StrCat("download ", input.name), *response);
}

absl::Status HttpWorkerApi::Upload(const core::Task& task, const OutputFile& output,
                                   const std::filesystem::path& source) {
  absl::StatusOr<api::HttpResponse> response = client_.PutFile(
      TaskTarget(task, absl::StrCat("outputs/", api::EncodeUrlPath(output.name))), source, 0,
      UINT64_MAX, {{"X-Lease-Id", task.lease_id}, {"X-Content-SHA256", output.sha256}});
  if (!response.ok()) return response.status();
  return StatusOfAnswer(absl::StrCat("upload ", output.name), *response);
}

absl::Status HttpWorkerApi::Place(const core::Task& task, const OutputFile& output,
                                  const std::string& file) {
  absl::StatusOr<api::HttpResponse> response =
      PostJson(TaskTarget(task, "placed"), {{"lease_id", task.lease_id},
                                            {"name", output.name},
                                            {"file", file},
                                            {"sha256", output.sha256},
                                            {"size", output.size}});
  if (!response.ok()) return response.status();
  return StatusOfAnswer(absl::StrCat("placed ", output.name), *response);
}

absl::Status HttpWorkerApi::Complete(const core::Task& task, const nlohmann::json& summary,
                                     const std::vector<OutputFile>& outputs) {
  nlohmann::json listed = nlohmann::json::array();
  for (const OutputFile& output : outputs) {
    listed.push_back({{"name", output.name}, {"sha256", output.sha256}, {"size", output.size}});
  }
  absl::StatusOr<api::HttpResponse> response =
      PostJson(TaskTarget(task, "complete"),
               {{"lease_id", task.lease_id}, {"summary", summary}, {"outputs", std::move(listed)}});
  if (!response.ok()) return response.status();
  return StatusOfAnswer("complete", *response);
}

absl::Status HttpWorkerApi::Fail(const core::Task& task, std::string_view message, bool retryable) {
  absl::StatusOr<api::HttpResponse> response = client_.Request(
      "POST", TaskTarget(task, "fail"),
      nlohmann::json{
          {"lease_id", task.lease_id}, {"message", std::string(message)}, {"retryable", retryable}}
          .dump(-1, ' ', false, nlohmann::json::error_handler_t::replace));
  if (!response.ok()) return response.status();
  return StatusOfAnswer("fail", *response);
}

}  // namespace citymesh::service
