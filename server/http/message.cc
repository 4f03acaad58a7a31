#include "server/http/message.h"

#include <algorithm>
#include <cctype>

#include "absl/strings/numbers.h"
#include "api/problem.h"
#include "server/store/strings.h"

namespace citymesh::server {
const std::string& Request::Header(const std::string& name) const {
  static const std::string kEmpty;
  auto it = headers.find(name);
  return it == headers.end() ? kEmpty : it->second;
}

const std::string* Response::FindHeader(std::string_view name) const {
  for (const auto& [key, value] : headers) {
    if (key.size() == name.size() &&
        std::equal(key.begin(), key.end(), name.begin(),
                   [](char a, char b) { return std::tolower(a) == std::tolower(b); })) {
      return &value;
    }
  }
  return nullptr;
}

Response JsonResponse(int status, const nlohmann::json& body) {
  Response response;
  response.status = status;
  response.content_type = "application/json";
  response.body = body.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
  return response;
}

Response TextResponse(int status, std::string content_type, std::string body) {
  Response response;
  response.status = status;
  response.content_type = std::move(content_type);
  response.body = std::move(body);
  return response;
}

absl::Status HttpError(int http_status, std::string_view type_slug, std::string_view detail,
                       std::optional<std::string> field) {
  absl::StatusCode code = http_status == 401   ? absl::StatusCode::kUnauthenticated
                          : http_status == 403 ? absl::StatusCode::kPermissionDenied
                          : http_status == 404 ? absl::StatusCode::kNotFound
                          : http_status == 409 ? absl::StatusCode::kFailedPrecondition
                          : http_status == 413 ? absl::StatusCode::kResourceExhausted
                          : http_status == 503 ? absl::StatusCode::kUnavailable
                          : http_status >= 500 ? absl::StatusCode::kInternal
                                               : absl::StatusCode::kInvalidArgument;
  absl::Status status(code, std::string(detail));
  status = api::WithHttpStatus(std::move(status), http_status);
  status = api::WithProblemType(std::move(status), std::string(type_slug));
  if (field) status = api::WithField(std::move(status), *field);
  return status;
}

absl::Status WithProblemField(absl::Status status, std::string field) {
  return api::WithField(std::move(status), std::move(field));
}

int HttpStatusOf(const absl::Status& status) { return api::FromStatus(status).status; }

std::optional<std::string> ProblemFieldOf(const absl::Status& status) {
  return api::FromStatus(status).field;
}

namespace {
void (*internal_error_hook)(const absl::Status&) = nullptr;
}  // namespace

void SetInternalErrorHook(void (*hook)(const absl::Status& status)) { internal_error_hook = hook; }

Response ProblemResponse(const absl::Status& status, const nlohmann::json& extra) {
  api::Problem problem = api::FromStatus(status);
  if (problem.status >= 500 && internal_error_hook != nullptr) internal_error_hook(status);
  if (extra.is_object()) {
    for (const auto& [key, value] : extra.items()) problem.extra[key] = value;
  }
  // Internal errors keep their cause in the server log, not in the answer.
  // 503 and 507 say what the client can do (wait, retry once space is freed).
  if (problem.status >= 500 && problem.status != 503 && problem.status != 507) {
    problem.detail = "the server failed to handle the request; see its log";
  }
  Response response = JsonResponse(problem.status, problem.ToJson());
  response.content_type = std::string(api::kProblemContentType);
  if (problem.status == 401) response.Header("WWW-Authenticate", "Bearer");
  return response;
}

std::optional<std::string> PercentDecode(std::string_view text) {
  std::string out;
  out.reserve(text.size());
  for (size_t i = 0; i < text.size(); ++i) {
    char c = text[i];
    if (c == '%') {
      if (i + 2 >= text.size()) return std::nullopt;
      auto hex = [](char h) -> int {
        if (h >= '0' && h <= '9') return h - '0';
        if (h >= 'a' && h <= 'f') return h - 'a' + 10;
        if (h >= 'A' && h <= 'F') return h - 'A' + 10;
        return -1;
      };
      int hi = hex(text[i + 1]), lo = hex(text[i + 2]);
      if (hi < 0 || lo < 0) return std::nullopt;
      out.push_back(static_cast<char>(hi * 16 + lo));
      i += 2;
    } else {
      out.push_back(c);
    }
  }
  return out;
}

void SplitTarget(std::string_view target, std::string& path,
                 std::map<std::string, std::string>& query) {
  size_t question = target.find('?');
  path = std::string(target.substr(0, question));
  if (question == std::string_view::npos) return;
  std::string_view rest = target.substr(question + 1);
  while (!rest.empty()) {
    size_t amp = rest.find('&');
    std::string_view pair = rest.substr(0, amp);
    size_t eq = pair.find('=');
    std::string key(pair.substr(0, eq));
    std::string value(eq == std::string_view::npos ? "" : pair.substr(eq + 1));
    for (char& c : value) {
      if (c == '+') c = ' ';
    }
    auto decoded_key = PercentDecode(key);
    auto decoded_value = PercentDecode(value);
    if (decoded_key && decoded_value && !decoded_key->empty()) {
      query.emplace(*decoded_key, *decoded_value);
    }
    if (amp == std::string_view::npos) break;
    rest = rest.substr(amp + 1);
  }
}

Response ServeInProcess(HttpApplication& app, Request request, size_t chunk) {
  if (!request.content_length) request.content_length = request.body.size();
  Plan plan = app.PlanFor(request);
  Response response;
  if (request.body.size() > plan.body_limit) {
    response = ProblemResponse(
        HttpError(413, "payload-too-large",
                  Cat("the request body is larger than the limit of ", plan.body_limit, " bytes")));
  } else if (!plan.stream_body) {
    response = app.Handle(request);
  } else {
    std::string body = std::move(request.body);
    request.body.clear();
    HttpApplication::Opened opened = app.OpenSink(request);
    if (opened.sink == nullptr) {
      response = std::move(opened.response);
    } else {
      absl::Status written = absl::OkStatus();
      for (size_t offset = 0; offset < body.size() && written.ok(); offset += chunk) {
        written = opened.sink->Write(body.data() + offset, std::min(chunk, body.size() - offset));
      }
      if (written.ok()) {
        response = opened.sink->Finish();
      } else {
        opened.sink->Abort();
        response = ProblemResponse(written);
      }
    }
  }
  app.Observe(request, response.status, 0.0);
  return response;
}

}  // namespace citymesh::server
