#include "worker/core/stage.h"

namespace citymesh::core {

bool IsDataError(const absl::Status& status) {
  switch (status.code()) {
    case absl::StatusCode::kInvalidArgument:
    case absl::StatusCode::kFailedPrecondition:
    case absl::StatusCode::kOutOfRange:
      return true;
    default:
      return false;
  }
}

int ExitCodeFor(const absl::Status& status) {
  if (status.ok()) return kStageOk;
  if (IsDataError(status)) return kStageDataError;
  if (status.code() == absl::StatusCode::kResourceExhausted) return kStageOutOfMemory;
  return kStageFailed;
}

bool IsRetryableExitCode(int exit_code) {
  return exit_code != kStageOk && exit_code != kStageDataError && exit_code != kStageUsageError;
}

}  // namespace citymesh::core
