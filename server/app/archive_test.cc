#include "server/app/archive.h"

#include <archive.h>
#include <archive_entry.h>
#include <gtest/gtest.h>

#include "server/app/test_util.h"

namespace citymesh::server {
namespace {
using testing::Harness;

struct Entry {
  Entry(std::string name, std::string data, mode_t type = AE_IFREG, std::string link = "",
        bool hardlink = false)
      : name(std::move(name)),
        data(std::move(data)),
        type(type),
        link(std::move(link)),
        hardlink(hardlink) {}
  std::string name;
  std::string data;
  mode_t type;
  std::string link;  // symlink target or hard link
  bool hardlink;
};

enum class Format { kTar, kTarGz, kZip };

std::string BuildArchive(const std::vector<Entry>& entries, Format format) {
  struct archive* a = archive_write_new();
  if (format == Format::kZip) {
    archive_write_set_format_zip(a);
  } else {
    archive_write_set_format_pax_restricted(a);
    if (format == Format::kTarGz) archive_write_add_filter_gzip(a);
  }
  std::vector<char> buffer(1 << 22);
  size_t used = 0;
  archive_write_open_memory(a, buffer.data(), buffer.size(), &used);
  for (const auto& e : entries) {
    struct archive_entry* entry = archive_entry_new();
    archive_entry_set_pathname(entry, e.name.c_str());
    archive_entry_set_filetype(entry, e.type);
    archive_entry_set_perm(entry, 0644);
    if (e.type == AE_IFLNK) archive_entry_set_symlink(entry, e.link.c_str());
    if (e.hardlink) archive_entry_set_hardlink(entry, e.link.c_str());
    if (e.type == AE_IFCHR) archive_entry_set_rdev(entry, 0x0103);
    archive_entry_set_size(entry, e.type == AE_IFREG && !e.hardlink ? e.data.size() : 0);
    archive_write_header(a, entry);
    if (e.type == AE_IFREG && !e.hardlink) archive_write_data(a, e.data.data(), e.data.size());
    archive_entry_free(entry);
  }
  archive_write_close(a);
  archive_write_free(a);
  return std::string(buffer.data(), used);
}

std::vector<Entry> GoodEntries() {
  return {{"images/", "", AE_IFDIR},
          {"images/a.jpg", Harness::ImageA()},
          {"images/b.jpg", Harness::ImageB()},
          {"notes.txt", "not part of the block"}};
}

TEST(Archive, StoresExpectedFilesFromTarTarGzAndZip) {
  for (Format format : {Format::kTar, Format::kTarGz, Format::kZip}) {
    Harness h;
    std::string id = h.CreateDataset();
    auto r = h.Call("POST", "/v1/datasets/" + id + "/archive", BuildArchive(GoodEntries(), format));
    ASSERT_EQ(r.status, 200) << r.body;
    EXPECT_EQ(r.json()["stored"].size(), 2u);
    EXPECT_EQ(r.json()["ignored_entries"], 1);
    EXPECT_EQ(h.Call("POST", "/v1/datasets/" + id + "/commit").status, 200);
    EXPECT_EQ(*ReadFileToString(h.dir() / "datasets" / id / "files" / "images" / "b.jpg"),
              Harness::ImageB());
  }
}

TEST(Archive, AcceptsTheBlockFolderAsTopLevelDirectory) {
  Harness h;
  std::string id = h.CreateDataset();
  auto r = h.Call("POST", "/v1/datasets/" + id + "/archive",
                  BuildArchive({{"./myblock/images/a.jpg", Harness::ImageA()},
                                {"myblock/images/b.jpg", Harness::ImageB()}},
                               Format::kTarGz));
  ASSERT_EQ(r.status, 200) << r.body;
  EXPECT_EQ(h.Call("POST", "/v1/datasets/" + id + "/commit").status, 200);
}

TEST(Archive, HostileEntriesRefuseTheWholeArchiveAndStoreNothing) {
  struct Case {
    const char* what;
    Entry entry;
    Format format;
  };
  std::vector<Case> cases = {
      {"zip-slip", {"../../evil.jpg", "x"}, Format::kZip},
      {"zip-slip in folder", {"images/../../../evil.jpg", "x"}, Format::kTar},
      {"absolute", {"/tmp/evil.jpg", "x"}, Format::kTar},
      {"absolute zip", {"/etc/cron.d/evil", "x"}, Format::kZip},
      {"symlink", {"images/link.jpg", "", AE_IFLNK, "/etc/passwd"}, Format::kTar},
      {"symlink zip", {"images/link.jpg", "", AE_IFLNK, "../../x"}, Format::kZip},
      {"hardlink", {"images/hard.jpg", "", AE_IFREG, "images/a.jpg", true}, Format::kTar},
      {"device", {"images/dev", "", AE_IFCHR}, Format::kTar},
      {"fifo", {"images/fifo", "", AE_IFIFO}, Format::kTar},
  };
  for (const auto& c : cases) {
    Harness h;
    std::string id = h.CreateDataset();
    // The hostile entry comes last, after good files that must not be stored either.
    auto entries = GoodEntries();
    entries.push_back(c.entry);
    auto r = h.Call("POST", "/v1/datasets/" + id + "/archive", BuildArchive(entries, c.format));
    EXPECT_EQ(r.status, 400) << c.what << ": " << r.body;
    EXPECT_EQ(r.content_type, "application/problem+json");
    EXPECT_EQ(r.json()["field"], c.entry.name) << c.what;
    auto dataset = h.Call("GET", "/v1/datasets/" + id).json();
    EXPECT_EQ(dataset["files_complete"], 1) << c.what;  // only block.json
    EXPECT_FALSE(std::filesystem::exists(h.dir() / "datasets" / id / "files" / "images")) << c.what;
    EXPECT_FALSE(std::filesystem::exists(h.dir() / "evil.jpg"));
    EXPECT_FALSE(std::filesystem::exists(std::filesystem::path("/tmp/evil.jpg")));
  }
}

TEST(Archive, WrongShaOrGarbageStoresNothing) {
  Harness h;
  std::string id = h.CreateDataset();
  auto r = h.Call(
      "POST", "/v1/datasets/" + id + "/archive",
      BuildArchive({{"images/b.jpg", Harness::ImageB()}, {"images/a.jpg", std::string(10000, 'z')}},
                   Format::kTar));
  EXPECT_EQ(r.status, 422) << r.body;
  EXPECT_EQ(r.json()["field"], "images/a.jpg");
  EXPECT_EQ(h.Call("GET", "/v1/datasets/" + id).json()["files_complete"], 1);
  auto garbage = h.Call("POST", "/v1/datasets/" + id + "/archive", std::string(5000, '\x7f'));
  EXPECT_EQ(garbage.status, 400) << garbage.body;
  EXPECT_EQ(garbage.json()["type"], "urn:citymesh:problem:unreadable-archive");
}

}  // namespace
}  // namespace citymesh::server
