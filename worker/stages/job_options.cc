#include "worker/stages/job_options.h"

#include <cmath>
#include <limits>

#include "absl/strings/str_cat.h"

namespace citymesh::stages {

JobOptionsReader::JobOptionsReader(const nlohmann::json& options, std::string stage)
    : pointer_("/options/" + stage) {
  if (!options.is_object()) return;
  auto it = options.find(stage);
  if (it == options.end() || it->is_null()) return;
  if (!it->is_object()) {
    status_ = absl::InvalidArgumentError(absl::StrCat(pointer_, ": expected an object"));
    return;
  }
  section_ = *it;
}

const nlohmann::json* JobOptionsReader::Member(const std::string& name) {
  known_.insert(name);
  if (!status_.ok()) return nullptr;
  auto it = section_.find(name);
  return it == section_.end() ? nullptr : &*it;
}

void JobOptionsReader::Fail(const std::string& name, const std::string& expected) {
  if (status_.ok()) {
    status_ = absl::InvalidArgumentError(absl::StrCat(pointer_, "/", name, ": expected ", expected,
                                                      ", got ", section_[name].dump()));
  }
}

JobOptionsReader& JobOptionsReader::Read(const std::string& name, int* value) {
  if (const nlohmann::json* m = Member(name)) {
    if (m->is_number_integer() && m->get<int64_t>() >= std::numeric_limits<int>::min() &&
        m->get<int64_t>() <= std::numeric_limits<int>::max()) {
      *value = m->get<int>();
    } else {
      Fail(name, "an integer");
    }
  }
  return *this;
}

JobOptionsReader& JobOptionsReader::Read(const std::string& name, int64_t* value) {
  if (const nlohmann::json* m = Member(name)) {
    // An unsigned value beyond int64's range is not an integer nlohmann reports as signed.
    if (m->is_number_integer() && !(m->is_number_unsigned() && m->get<uint64_t>() >
                                        static_cast<uint64_t>(std::numeric_limits<int64_t>::max()))) {
      *value = m->get<int64_t>();
    } else {
      Fail(name, "an integer");
    }
  }
  return *this;
}

JobOptionsReader& JobOptionsReader::Read(const std::string& name, double* value) {
  if (const nlohmann::json* m = Member(name)) {
    if (m->is_number() && std::isfinite(m->get<double>())) {
      *value = m->get<double>();
    } else {
      Fail(name, "a number");
    }
  }
  return *this;
}

JobOptionsReader& JobOptionsReader::Read(const std::string& name, bool* value) {
  if (const nlohmann::json* m = Member(name)) {
    if (m->is_boolean()) {
      *value = m->get<bool>();
    } else {
      Fail(name, "true or false");
    }
  }
  return *this;
}

JobOptionsReader& JobOptionsReader::Read(const std::string& name, std::string* value) {
  if (const nlohmann::json* m = Member(name)) {
    if (m->is_string()) {
      *value = m->get<std::string>();
    } else {
      Fail(name, "a string");
    }
  }
  return *this;
}

absl::Status JobOptionsReader::Finish() const {
  if (!status_.ok()) return status_;
  for (const auto& [name, value] : section_.items()) {
    if (!known_.count(name)) {
      std::string known;
      for (const std::string& k : known_) known += (known.empty() ? "" : ", ") + k;
      return absl::InvalidArgumentError(
          absl::StrCat(pointer_, "/", name, ": unknown option (known: ", known, ")"));
    }
  }
  return absl::OkStatus();
}

}  // namespace citymesh::stages
