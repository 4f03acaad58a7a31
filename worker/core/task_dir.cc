#include "worker/core/task_dir.h"

#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <fstream>
#include <sstream>
#include <system_error>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"

namespace citymesh::core {
namespace fs = std::filesystem;

absl::Status CheckSafeRelativeName(std::string_view name) {
  // Debian's abseil is built with its own string_view type, not std::string_view.
  const absl::string_view name_view(name.data(), name.size());
  auto bad = [&](absl::string_view why) {
    return absl::InvalidArgumentError(absl::StrCat("unsafe name \"", name_view, "\": ", why));
  };
  if (name.empty()) return bad("empty");
  if (name.front() == '/') return bad("absolute path");
  if (name.find('\0') != std::string_view::npos) return bad("contains NUL");
  if (name.find('\\') != std::string_view::npos) return bad("contains a backslash");
  for (absl::string_view segment : absl::StrSplit(name_view, '/')) {
    if (segment.empty()) return bad("empty path segment");
    if (segment == "." || segment == "..") return bad("'.' or '..' segment");
  }
  return absl::OkStatus();
}

absl::StatusOr<TaskDir> TaskDir::Create(fs::path root) {
  std::error_code error;
  for (const fs::path& dir : {root, root / "inputs", root / "outputs"}) {
    fs::create_directories(dir, error);
    if (error) {
      return absl::InternalError(
          absl::StrCat("cannot create ", dir.string(), ": ", error.message()));
    }
  }
  return TaskDir(std::move(root));
}

absl::StatusOr<fs::path> TaskDir::InputPath(std::string_view name) const {
  if (absl::Status s = CheckSafeRelativeName(name); !s.ok()) return s;
  return inputs_dir() / fs::path(std::string(name));
}

absl::StatusOr<fs::path> TaskDir::OutputPath(std::string_view name) const {
  if (absl::Status s = CheckSafeRelativeName(name); !s.ok()) return s;
  fs::path path = outputs_dir() / fs::path(std::string(name));
  std::error_code error;
  fs::create_directories(path.parent_path(), error);
  if (error) {
    return absl::InternalError(
        absl::StrCat("cannot create ", path.parent_path().string(), ": ", error.message()));
  }
  return path;
}

absl::Status TaskDir::WriteTask(const Task& task) const {
  return WriteFileAtomically(task_json(), ToJson(task).dump(2));
}

absl::StatusOr<Task> TaskDir::ReadTask() const {
  absl::StatusOr<nlohmann::json> json = ReadJsonFile(task_json());
  if (!json.ok()) return json.status();
  return TaskFromJson(*json);
}

absl::Status TaskDir::WriteSummary(const nlohmann::json& summary) const {
  return WriteFileAtomically(summary_json(), summary.dump(2));
}

absl::StatusOr<nlohmann::json> TaskDir::ReadSummary() const {
  if (!fs::exists(summary_json())) return nlohmann::json::object();
  return ReadJsonFile(summary_json());
}

absl::StatusOr<std::vector<std::string>> TaskDir::ListOutputs() const {
  std::vector<std::string> names;
  std::error_code error;
  if (!fs::exists(outputs_dir(), error)) return names;
  for (auto it = fs::recursive_directory_iterator(outputs_dir(), error);
       !error && it != fs::recursive_directory_iterator(); it.increment(error)) {
    if (it->is_regular_file()) {
      names.push_back(fs::relative(it->path(), outputs_dir()).generic_string());
    }
  }
  if (error) {
    return absl::InternalError(
        absl::StrCat("cannot list ", outputs_dir().string(), ": ", error.message()));
  }
  std::sort(names.begin(), names.end());
  return names;
}

absl::StatusOr<std::string> ReadFileToString(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) {
    return absl::NotFoundError(
        absl::StrCat(path.string(), ": cannot open: ", std::strerror(errno)));
  }
  std::ostringstream content;
  content << in.rdbuf();
  if (in.bad()) return absl::DataLossError(absl::StrCat(path.string(), ": read error"));
  return std::move(content).str();
}

absl::Status WriteFileAtomically(const fs::path& path, std::string_view content) {
  fs::path temporary = path;
  temporary += absl::StrCat(".tmp.", ::getpid());
  {
    std::ofstream out(temporary, std::ios::binary | std::ios::trunc);
    if (!out) {
      return absl::InternalError(
          absl::StrCat(temporary.string(), ": cannot create: ", std::strerror(errno)));
    }
    out.write(content.data(), static_cast<std::streamsize>(content.size()));
    out.flush();
    if (!out) return absl::InternalError(absl::StrCat(temporary.string(), ": write error"));
  }
  std::error_code error;
  fs::rename(temporary, path, error);
  if (error) {
    return absl::InternalError(
        absl::StrCat("cannot rename to ", path.string(), ": ", error.message()));
  }
  return absl::OkStatus();
}

absl::StatusOr<nlohmann::json> ReadJsonFile(const fs::path& path) {
  absl::StatusOr<std::string> text = ReadFileToString(path);
  if (!text.ok()) return text.status();
  nlohmann::json json = nlohmann::json::parse(*text, nullptr, /*allow_exceptions=*/false);
  if (json.is_discarded()) {
    return absl::InvalidArgumentError(absl::StrCat(path.filename().string(), ": not valid JSON"));
  }
  return json;
}

}  // namespace citymesh::core
