// Writes the body of a file upload to its part file and hashes it, on two helper threads, while
// the I/O thread goes on receiving (server/app/datasets.cc, FileUploadSink).
//
// Why: an upload is network + SHA-256 + disk. Done in turn on the I/O thread they add up; here
// the receive of a piece overlaps the hash and the pwrite of earlier ones, so the slowest of the
// three sets the pace. Each piece is copied once, into a ring of kDepth buffers (kDepth MiB per
// upload with the listener's 1 MiB pieces); the I/O thread waits only when all are in use.
//
// Disk: every kWritebackStepBytes the writer starts writeback of the newest step and waits for
// the one before, then drops it from the page cache, so an upload holds at most two steps of
// dirty pages and does not push other data out of the cache. Every kFlushStepBytes a third
// helper calls fdatasync, so the device's own cache is flushed while the body still arrives:
// on these virtio disks the flush is what costs (0.25 s of a 512 MiB upload when it all came at
// the end, before the row could commit), not the writeback. Durability is unchanged: nothing
// counts as stored before Drain() and the caller's own fdatasync.
//
// Measured (tests/bench/bench_server.py, 512 MiB, loopback, 2 cores): 0.87 s per upload with
// hash + write on the I/O thread, 0.62-0.77 s with this pipeline at kDepth 16 (0.62 s at 32,
// which costs twice the memory per upload).
//
// Small pieces before the first large one are written and hashed inline: a thread hand-over
// costs more than it saves, and a body of a few KiB never starts the threads.
#pragma once

#include <array>
#include <condition_variable>
#include <cstdint>
#include <filesystem>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "absl/status/status.h"
#include "api/sha256.h"

namespace citymesh::server {

class UploadPipeline {
 public:
  static constexpr size_t kParallelMinBytes = 128 << 10;
  static constexpr int kDepth = 16;
  static constexpr int64_t kWritebackStepBytes = int64_t{8} << 20;
  static constexpr int64_t kFlushStepBytes = int64_t{64} << 20;

  // Writes at `offset` onwards of `fd` (not owned; `path` only names it in errors) and feeds
  // every byte to `hasher` unless it is null (which may have hashed earlier bytes already).
  UploadPipeline(int fd, std::filesystem::path path, int64_t offset,
                 std::unique_ptr<api::Sha256> hasher);
  ~UploadPipeline();  // drains, then joins the helpers
  UploadPipeline(const UploadPipeline&) = delete;
  UploadPipeline& operator=(const UploadPipeline&) = delete;

  // Queues a copy of the bytes (or writes them at once, see above). An error of an earlier
  // write is returned here, and no more bytes are taken after it.
  absl::Status Add(const char* data, size_t size);
  // Waits until everything added is written and hashed; the first write error, if any.
  absl::Status Drain();
  // Bytes written to the file so far; after Drain(), every byte before the first error.
  int64_t written() const;
  // Drains, then the SHA-256 (hex) of all bytes the hasher saw; only with a hasher.
  std::string FinalHex();
  // Drains, then gives the hasher back to go on with a later request, or null when there is
  // none or a write failed (it would then cover bytes that are not in the file).
  std::unique_ptr<api::Sha256> TakeHasher();

 private:
  struct Piece {
    std::vector<char> bytes;
  };
  void StartThreads();
  void HashLoop();
  void WriteLoop();
  void FlushLoop();
  // On the writer thread, or inline (on_writer false: no flusher to ask yet).
  absl::Status WritePiece(const char* data, size_t size, bool on_writer);
  absl::Status StartWriteback(bool on_writer);

  const int fd_;
  const std::filesystem::path path_;
  const int64_t start_;
  std::unique_ptr<api::Sha256> hasher_;  // null: no hashing

  mutable std::mutex mutex_;
  std::condition_variable cv_;
  std::array<Piece, kDepth> ring_;
  // Sequence numbers of pieces: slot n % kDepth holds piece n while hashed_ <= n or wrote_ <= n.
  uint64_t added_ = 0, hashed_ = 0, wrote_ = 0;
  bool quit_ = false;
  bool threads_ = false;
  bool flush_pending_ = false;  // the writer asked the flusher for an fdatasync
  absl::Status error_;  // the first write error
  int64_t written_ = 0;  // guarded by mutex_ once the threads run
  // Writer thread only (or inline before the threads start): the file offset written up to,
  // and up to which writeback was started, has finished, and was flushed.
  int64_t file_end_, writeback_from_, settled_to_, flushed_to_;
  std::thread hash_thread_, write_thread_, flush_thread_;
};

}  // namespace citymesh::server
