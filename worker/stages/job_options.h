// Reads one stage's member of the job options ({"features": {"max_features": 4000}, ...}) into
// its Options struct, field by field. A wrong type or an unknown member is a data error whose
// message names the JSON pointer ("/options/features/max_features: expected an integer"), so a
// typo in a job request fails loudly instead of silently running with the default.
#pragma once

#include <cstdint>
#include <set>
#include <string>

#include "absl/status/status.h"
#include "nlohmann/json.hpp"

namespace citymesh::stages {

class JobOptionsReader {
 public:
  // `options` is Task::options; `stage` the member name (usually the stage name).
  JobOptionsReader(const nlohmann::json& options, std::string stage);

  // Each overwrites *value when the member is present and has the right type.
  JobOptionsReader& Read(const std::string& name, int* value);
  JobOptionsReader& Read(const std::string& name, int64_t* value);
  JobOptionsReader& Read(const std::string& name, double* value);
  JobOptionsReader& Read(const std::string& name, bool* value);
  JobOptionsReader& Read(const std::string& name, std::string* value);

  // OK, or the first problem: the member is not an object, a type error, or a member that no
  // Read call asked for.
  absl::Status Finish() const;

 private:
  const nlohmann::json* Member(const std::string& name);
  void Fail(const std::string& name, const std::string& expected);

  nlohmann::json section_ = nlohmann::json::object();
  std::string pointer_;  // "/options/<stage>"
  std::set<std::string> known_;
  absl::Status status_;
};

}  // namespace citymesh::stages
