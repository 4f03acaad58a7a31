// The same seed gives byte-identical output: every file of two runs hashes the same.
#include <gtest/gtest.h>

#include <map>

#include "tests/sanitizer.h"
#include "tests/sim/scene.h"
#include "tests/sim/sim_test_util.h"

namespace citymesh::sim::testing {
namespace {

std::map<std::string, std::string> HashTree(const fs::path& root) {
  std::map<std::string, std::string> out;
  for (const auto& e : fs::recursive_directory_iterator(root)) {
    if (!e.is_regular_file()) continue;
    std::ifstream f(e.path(), std::ios::binary);
    const std::string bytes((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
    out[fs::relative(e.path(), root).string()] = Sha256Hex(bytes.data(), bytes.size());
  }
  return out;
}

TEST(Determinism, SameSeedGivesByteIdenticalOutput) {
  if (CITYMESH_UNDER_ASAN) {
    GTEST_SKIP() << "two tiny blocks take 8 minutes under ASan, and sim/block already renders "
                    "that preset there; byte identity is checked by the normal build";
  }
  const fs::path a = GenerateTiny("det-a", 11);
  const fs::path b = GenerateTiny("det-b", 11);
  const auto ha = HashTree(a), hb = HashTree(b);
  EXPECT_GT(ha.size(), 200u);
  ASSERT_EQ(ha.size(), hb.size());
  int differing = 0;
  for (const auto& [path, hash] : ha) {
    ASSERT_TRUE(hb.count(path)) << path;
    if (hb.at(path) != hash) {
      ++differing;
      ADD_FAILURE() << path << " differs between two runs with the same seed";
    }
  }
  EXPECT_EQ(differing, 0);
  std::error_code ec;
  fs::remove_all(a.parent_path(), ec);
  fs::remove_all(b.parent_path(), ec);
}

TEST(Determinism, AnotherSeedGivesAnotherCity) {
  const SceneConfig cfg;
  const Scene s1 = BuildScene(cfg, 1), s1b = BuildScene(cfg, 1), s2 = BuildScene(cfg, 2);
  EXPECT_TRUE(s1.vertices == s1b.vertices);
  EXPECT_FALSE(s1.vertices == s2.vertices);
}

}  // namespace
}  // namespace citymesh::sim::testing
