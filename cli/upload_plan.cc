#include "cli/upload_plan.h"

#include <algorithm>

namespace citymesh::cli {

std::vector<Chunk> PlanChunks(uint64_t file_size, uint64_t stored_bytes, uint64_t chunk_bytes) {
  std::vector<Chunk> chunks;
  if (chunk_bytes == 0) chunk_bytes = kDefaultChunkBytes;
  if (file_size == 0) {
    if (stored_bytes == 0) chunks.push_back({0, 0});
    return chunks;
  }
  // Every byte stored but the file not complete (the server stopped between storing the last
  // chunk and finishing the file): re-sending the last byte makes it verify and finish the file.
  if (stored_bytes == file_size) chunks.push_back({file_size - 1, 1});
  for (uint64_t offset = stored_bytes; offset < file_size; offset += chunk_bytes) {
    chunks.push_back({offset, std::min(chunk_bytes, file_size - offset)});
  }
  return chunks;
}

std::string ContentRange(const Chunk& chunk, uint64_t file_size) {
  if (chunk.length == 0) return "";
  return "bytes " + std::to_string(chunk.offset) + "-" +
         std::to_string(chunk.offset + chunk.length - 1) + "/" + std::to_string(file_size);
}

uint64_t BackoffMillis(int attempt, uint64_t base_ms, uint64_t cap_ms) {
  if (attempt < 1) attempt = 1;
  uint64_t delay = base_ms;
  for (int i = 1; i < attempt && delay < cap_ms; ++i) delay *= 2;
  return std::min(delay, cap_ms);
}

}  // namespace citymesh::cli
