// Chunk planning for resumable uploads (PUT with Content-Range, api/README.md): which byte
// ranges of a file still have to be sent after the server reported `stored_bytes` (HEAD's
// Upload-Offset), and the header values for them.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace citymesh::cli {

inline constexpr uint64_t kDefaultChunkBytes = 8ull << 20;  // 8 MiB

struct Chunk {
  uint64_t offset = 0;
  uint64_t length = 0;
  bool operator==(const Chunk&) const = default;
};

// The chunks of [stored_bytes, file_size) of at most chunk_bytes each. Nothing when the file is
// fully stored; an offset beyond the file (a server that stored more than we have) also plans
// nothing, and the caller reports it. An empty file plans one empty chunk (it must still be sent).
std::vector<Chunk> PlanChunks(uint64_t file_size, uint64_t stored_bytes, uint64_t chunk_bytes);

// "bytes START-END/TOTAL" (END inclusive), or "" for an empty chunk (sent without the header).
std::string ContentRange(const Chunk& chunk, uint64_t file_size);

// Doubling back-off for retries after connection errors and 5xx: attempt 1 → base, capped.
uint64_t BackoffMillis(int attempt, uint64_t base_ms = 250, uint64_t cap_ms = 8000);

}  // namespace citymesh::cli
