#include "server/app/upload_pipeline.h"

#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <system_error>

#include "server/store/blob.h"

namespace citymesh::server {

UploadPipeline::UploadPipeline(int fd, std::filesystem::path path, int64_t offset,
                               std::unique_ptr<api::Sha256> hasher)
    : fd_(fd),
      path_(std::move(path)),
      start_(offset),
      hasher_(std::move(hasher)),
      file_end_(offset),
      writeback_from_(offset),
      settled_to_(offset),
      flushed_to_(offset) {}

UploadPipeline::~UploadPipeline() {
  if (!threads_) return;
  Drain().IgnoreError();
  {
    std::lock_guard lock(mutex_);
    quit_ = true;
  }
  cv_.notify_all();
  hash_thread_.join();
  write_thread_.join();
  flush_thread_.join();
}

void UploadPipeline::StartThreads() {
  try {
    write_thread_ = std::thread([this] { WriteLoop(); });
  } catch (const std::system_error&) {
    return;  // out of threads: go on inline rather than fail the upload
  }
  try {
    hash_thread_ = std::thread([this] { HashLoop(); });
    flush_thread_ = std::thread([this] { FlushLoop(); });
  } catch (const std::system_error&) {
    {
      std::lock_guard lock(mutex_);
      quit_ = true;
    }
    cv_.notify_all();
    for (std::thread* t : {&write_thread_, &hash_thread_})
      if (t->joinable()) t->join();
    quit_ = false;
    return;
  }
  threads_ = true;
}

absl::Status UploadPipeline::Add(const char* data, size_t size) {
  if (size == 0) return absl::OkStatus();
  if (!threads_ && size >= kParallelMinBytes) StartThreads();
  if (!threads_) {
    if (!error_.ok()) return error_;
    if (hasher_) hasher_->Update(data, size);
    error_ = WritePiece(data, size, /*on_writer=*/false);
    return error_;
  }
  std::unique_lock lock(mutex_);
  // A slot is free once both helpers are past the piece it held.
  cv_.wait(lock, [&] {
    return !error_.ok() || added_ - std::min(hashed_, wrote_) < static_cast<uint64_t>(kDepth);
  });
  if (!error_.ok()) return error_;
  Piece& piece = ring_[added_ % kDepth];
  lock.unlock();
  piece.bytes.assign(data, data + size);  // no helper touches this slot now
  lock.lock();
  ++added_;
  lock.unlock();
  cv_.notify_all();
  return absl::OkStatus();
}

absl::Status UploadPipeline::Drain() {
  if (!threads_) return error_;
  std::unique_lock lock(mutex_);
  cv_.wait(lock, [&] { return hashed_ == added_ && wrote_ == added_ && !flush_pending_; });
  return error_;
}

int64_t UploadPipeline::written() const {
  std::lock_guard lock(mutex_);
  return written_;
}

std::string UploadPipeline::FinalHex() {
  Drain().IgnoreError();
  return hasher_ ? hasher_->FinalHex() : std::string();
}

std::unique_ptr<api::Sha256> UploadPipeline::TakeHasher() {
  if (!Drain().ok()) return nullptr;
  return std::move(hasher_);
}

void UploadPipeline::FlushLoop() {
  std::unique_lock lock(mutex_);
  while (true) {
    cv_.wait(lock, [&] { return quit_ || flush_pending_; });
    if (!flush_pending_) return;
    lock.unlock();
    // Not a hint: the kernel reports a writeback error to one fdatasync per open file only, so
    // an error seen here would be missing from the caller's.
    absl::Status status =
        ::fdatasync(fd_) == 0 ? absl::OkStatus() : FileError("fdatasync", path_, errno);
    lock.lock();
    if (!status.ok() && error_.ok()) error_ = status;
    flush_pending_ = false;
    cv_.notify_all();
  }
}

void UploadPipeline::HashLoop() {
  std::unique_lock lock(mutex_);
  while (true) {
    cv_.wait(lock, [&] { return quit_ || hashed_ < added_; });
    if (hashed_ == added_) return;  // quit_ with nothing left
    const Piece& piece = ring_[hashed_ % kDepth];
    lock.unlock();
    if (hasher_) hasher_->Update(piece.bytes.data(), piece.bytes.size());
    lock.lock();
    ++hashed_;
    cv_.notify_all();
  }
}

void UploadPipeline::WriteLoop() {
  std::unique_lock lock(mutex_);
  while (true) {
    cv_.wait(lock, [&] { return quit_ || wrote_ < added_; });
    if (wrote_ == added_) return;
    const Piece& piece = ring_[wrote_ % kDepth];
    const bool failed = !error_.ok();
    lock.unlock();
    // After an error the rest is dropped (Add refuses more), so the file ends at the error.
    absl::Status status =
        failed ? absl::OkStatus() : WritePiece(piece.bytes.data(), piece.bytes.size(), true);
    lock.lock();
    if (!status.ok() && error_.ok()) error_ = status;
    ++wrote_;
    cv_.notify_all();
  }
}

absl::Status UploadPipeline::WritePiece(const char* data, size_t size, bool on_writer) {
  size_t done = 0;
  while (done < size) {
    ssize_t n = ::pwrite(fd_, data + done, size - done, file_end_);
    if (n < 0) {
      if (errno == EINTR) continue;
      return FileError("writing", path_, errno);
    }
    done += n;
    file_end_ += n;
    std::lock_guard lock(mutex_);
    written_ = file_end_ - start_;
  }
  return StartWriteback(on_writer);
}

absl::Status UploadPipeline::StartWriteback(bool on_writer) {
  const int64_t end = file_end_;
  if (end - writeback_from_ < kWritebackStepBytes) return absl::OkStatus();
  // Hints: if one fails, the caller's fdatasync still writes everything.
  ::sync_file_range(fd_, writeback_from_, end - writeback_from_, SYNC_FILE_RANGE_WRITE);
  if (writeback_from_ > settled_to_) {
    const int64_t length = writeback_from_ - settled_to_;
    if (::sync_file_range(fd_, settled_to_, length,
                          SYNC_FILE_RANGE_WAIT_BEFORE | SYNC_FILE_RANGE_WRITE |
                              SYNC_FILE_RANGE_WAIT_AFTER) == 0) {
      ::posix_fadvise(fd_, settled_to_, length, POSIX_FADV_DONTNEED);
    }
    settled_to_ = writeback_from_;
  }
  writeback_from_ = end;
  if (on_writer && settled_to_ - flushed_to_ >= kFlushStepBytes) {
    std::lock_guard lock(mutex_);
    if (!flush_pending_) {  // else the flusher is still busy: ask again at the next step
      flush_pending_ = true;
      flushed_to_ = settled_to_;
      cv_.notify_all();
    }
  }
  return absl::OkStatus();
}

}  // namespace citymesh::server
