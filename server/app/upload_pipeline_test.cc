// UploadPipeline: the bytes land in the file in order at the right offset, the hash covers them
// all, whether the pieces go inline, through the helpers or both; a write error is reported by
// Add and Drain, naming the file, and nothing after it is written.
#include "server/app/upload_pipeline.h"

#include <fcntl.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <random>

#include "api/sha256.h"

namespace citymesh::server {
namespace {
namespace fs = std::filesystem;

class UploadPipelineTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("citymesh-upload-pipeline-" + std::to_string(::getpid()) + "-" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::create_directories(dir_);
    path_ = dir_ / "file.part";
  }
  void TearDown() override { fs::remove_all(dir_); }

  static std::string Bytes(size_t size, uint32_t seed) {
    std::mt19937 rng(seed);
    std::string s(size, '\0');
    for (char& c : s) c = static_cast<char>(rng());
    return s;
  }
  std::string FileContent() const {
    std::ifstream f(path_, std::ios::binary);
    return std::string((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  }

  fs::path dir_, path_;
};

// Piece sizes as the listener hands them: a small first piece (body bytes that came with the
// head), then mostly 1 MiB, some odd sizes and small ones in between.
std::vector<size_t> PieceSizes(size_t total) {
  std::vector<size_t> sizes = {3000};
  std::mt19937 rng(7);
  size_t sum = sizes[0];
  while (sum < total) {
    size_t pick = rng() % 10;
    size_t size = pick < 7 ? size_t{1} << 20 : pick < 9 ? 1 + rng() % (300 << 10) : 17;
    size = std::min(size, total - sum);
    sizes.push_back(size);
    sum += size;
  }
  return sizes;
}

void Feed(UploadPipeline* pipeline, const std::string& data, const std::vector<size_t>& sizes) {
  size_t at = 0;
  for (size_t size : sizes) {
    ASSERT_TRUE(pipeline->Add(data.data() + at, size).ok());
    at += size;
  }
}

TEST_F(UploadPipelineTest, LargeUploadLandsInOrderAfterTheStoredBytesAndHashesAll) {
  // Past kFlushStepBytes, so the flusher runs as well as the writer and the hasher.
  const std::string stored = "already stored bytes|";
  const std::string data = Bytes(UploadPipeline::kFlushStepBytes + (9 << 20) + 123, 1);
  {
    std::ofstream(path_, std::ios::binary) << stored;
  }
  const int fd = ::open(path_.c_str(), O_WRONLY);
  ASSERT_GE(fd, 0);
  std::string hex;
  {
    UploadPipeline pipeline(fd, path_, static_cast<int64_t>(stored.size()), std::make_unique<api::Sha256>());
    Feed(&pipeline, data, PieceSizes(data.size()));
    ASSERT_TRUE(pipeline.Drain().ok());
    EXPECT_EQ(pipeline.written(), static_cast<int64_t>(data.size()));
    hex = pipeline.FinalHex();
  }
  ::close(fd);
  EXPECT_EQ(hex, api::Sha256Hex(data));
  const std::string content = FileContent();
  ASSERT_EQ(content.size(), stored.size() + data.size());
  EXPECT_TRUE(content == stored + data) << "bytes out of order or misplaced";
}

TEST_F(UploadPipelineTest, SmallPiecesAloneAreWrittenInline) {
  const std::string data = Bytes(100 << 10, 2);
  const int fd = ::open(path_.c_str(), O_WRONLY | O_CREAT, 0644);
  ASSERT_GE(fd, 0);
  UploadPipeline pipeline(fd, path_, 0, std::make_unique<api::Sha256>());
  Feed(&pipeline, data, {1, 4096, 50000, data.size() - 54097});
  // Inline: written before Add returns, no Drain needed.
  EXPECT_EQ(pipeline.written(), static_cast<int64_t>(data.size()));
  EXPECT_EQ(pipeline.FinalHex(), api::Sha256Hex(data));
  ::close(fd);
  EXPECT_TRUE(FileContent() == data);
}

TEST_F(UploadPipelineTest, WithoutHashOnlyWrites) {
  const std::string data = Bytes(5 << 20, 3);
  const int fd = ::open(path_.c_str(), O_WRONLY | O_CREAT, 0644);
  ASSERT_GE(fd, 0);
  {
    UploadPipeline pipeline(fd, path_, 0, nullptr);
    Feed(&pipeline, data, PieceSizes(data.size()));
  }  // the destructor drains
  ::close(fd);
  EXPECT_TRUE(FileContent() == data);
}

TEST_F(UploadPipelineTest, AHasherTakenBackGoesOnInTheNextRequest) {
  // Two requests (Content-Range chunks): the second continues the first's hash.
  const std::string data = Bytes((3 << 20) + 5, 5);
  const size_t cut = (1 << 20) + 77;
  const int fd = ::open(path_.c_str(), O_WRONLY | O_CREAT, 0644);
  ASSERT_GE(fd, 0);
  std::unique_ptr<api::Sha256> hasher;
  {
    UploadPipeline first(fd, path_, 0, std::make_unique<api::Sha256>());
    Feed(&first, data.substr(0, cut), {cut});
    hasher = first.TakeHasher();
  }
  ASSERT_NE(hasher, nullptr);
  UploadPipeline second(fd, path_, static_cast<int64_t>(cut), std::move(hasher));
  Feed(&second, data.substr(cut), {data.size() - cut});
  EXPECT_EQ(second.FinalHex(), api::Sha256Hex(data));
  ::close(fd);
  EXPECT_TRUE(FileContent() == data);
}

TEST_F(UploadPipelineTest, WriteErrorIsReportedNamingTheFileAndStopsTheUpload) {
  // A descriptor open for reading only: every pwrite fails (EBADF), on the helper or inline.
  { std::ofstream(path_, std::ios::binary) << "x"; }
  for (size_t first_piece : {size_t{1} << 20, size_t{100}}) {
    const int fd = ::open(path_.c_str(), O_RDONLY);
    ASSERT_GE(fd, 0);
    UploadPipeline pipeline(fd, path_, 0, std::make_unique<api::Sha256>());
    const std::string data = Bytes(first_piece, 4);
    absl::Status status = pipeline.Add(data.data(), data.size());
    // Queued pieces fail later: a few more are taken before Add reports it.
    for (int i = 0; status.ok() && i < 2 * UploadPipeline::kDepth + 2; ++i) {
      status = pipeline.Add(data.data(), data.size());
      if (status.ok()) status = pipeline.Drain();
    }
    ASSERT_FALSE(status.ok()) << first_piece;
    EXPECT_NE(std::string(status.message()).find(path_.string()), std::string::npos) << status;
    EXPECT_FALSE(pipeline.Drain().ok());
    EXPECT_FALSE(pipeline.Add(data.data(), data.size()).ok());
    EXPECT_EQ(pipeline.written(), 0);
    EXPECT_EQ(pipeline.TakeHasher(), nullptr) << "it hashed bytes that are not in the file";
    ::close(fd);
  }
}

}  // namespace
}  // namespace citymesh::server
