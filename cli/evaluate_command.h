// `citymesh evaluate RESULT_DIR [--truth BLOCK/truth] [--block BLOCK]` (issue [G] item 4):
// re-scores a finished result folder (from `citymesh run` or `citymesh fetch`) with the
// evaluate stage's library, writing report.json, report.html, cmd.ply and cmd.glb into it.
#pragma once

#include <filesystem>
#include <string>

namespace citymesh::cli {

struct EvaluateCommandOptions {
  std::filesystem::path result_dir;
  std::filesystem::path truth_dir;  // empty: no truth
  std::filesystem::path block_dir;  // empty: the truth folder's parent
};

// Exit code: 0 written, 1 evaluation failed, 2 bad usage (no block folder, missing files).
int EvaluateResult(const EvaluateCommandOptions& options);

}  // namespace citymesh::cli
