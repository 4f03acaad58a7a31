#include "worker/service/child_process.h"

#include <signal.h>

#include <algorithm>
#include <chrono>
#include <string>
#include <vector>

#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace citymesh::service {
namespace {
using ::testing::ElementsAre;
using namespace std::chrono_literals;

struct Collected {
  std::vector<std::string> out, err;
  ChildExit exit;
};

Collected RunToEnd(ChildSpec spec) {
  Collected result;
  absl::StatusOr<std::unique_ptr<ChildProcess>> child = ChildProcess::Start(spec);
  EXPECT_TRUE(child.ok()) << child.status();
  if (!child.ok()) return result;
  while ((*child)->Pump(
      1000ms, [&](std::string_view l) { result.out.emplace_back(l); },
      [&](std::string_view l) { result.err.emplace_back(l); })) {
  }
  result.exit = (*child)->Wait();
  return result;
}

ChildSpec Shell(std::string script) {
  ChildSpec spec;
  spec.argv = {"/bin/sh", "-c", std::move(script)};
  return spec;
}

TEST(ChildProcess, SplitsStdoutAndStderrIntoLines) {
  Collected r = RunToEnd(Shell("printf 'a\\nb'; echo e1 >&2; echo e2 >&2; exit 3"));
  EXPECT_THAT(r.out, ElementsAre("a", "b"));  // the unterminated last line is delivered too
  EXPECT_THAT(r.err, ElementsAre("e1", "e2"));
  EXPECT_FALSE(r.exit.signaled);
  EXPECT_EQ(r.exit.exit_code, 3);
  EXPECT_EQ(r.exit.Describe(), "exit code 3");
}

TEST(ChildProcess, ReportsDeathBySignal) {
  Collected r = RunToEnd(Shell("kill -ABRT $$"));
  EXPECT_TRUE(r.exit.signaled);
  EXPECT_EQ(r.exit.signal, SIGABRT);
  EXPECT_THAT(r.exit.Describe(), ::testing::HasSubstr("signal 6"));
}

TEST(ChildProcess, AppliesTheAddressSpaceLimit) {
  ChildSpec spec = Shell("ulimit -v");
  spec.memory_limit_bytes = 512ull << 20;
  Collected r = RunToEnd(spec);
  EXPECT_THAT(r.out, ElementsAre(std::to_string(512 * 1024)));  // KiB
}

TEST(ChildProcess, CutsOverlongLines) {
  Collected r = RunToEnd(Shell("head -c 200000 /dev/zero | tr '\\0' x; echo; echo next"));
  ASSERT_EQ(r.out.size(), 2u);
  EXPECT_EQ(r.out[0].size(), ChildProcess::kMaxLineBytes);
  EXPECT_EQ(r.out[1], "next");
}

TEST(ChildProcess, KillGroupTakesGrandchildrenToo) {
  auto child = ChildProcess::Start(Shell("sleep 100 & sleep 100 & echo started; wait"));
  ASSERT_TRUE(child.ok());
  std::vector<std::string> out;
  auto collect = [&](std::string_view l) { out.emplace_back(l); };
  while (out.empty()) (*child)->Pump(1000ms, collect, collect);
  const auto start = std::chrono::steady_clock::now();
  (*child)->KillGroup();
  // The pipes close only when the grandchildren (holding them) are gone too.
  while ((*child)->Pump(1000ms, collect, collect)) {
  }
  EXPECT_LT(std::chrono::steady_clock::now() - start, 5s);
  ChildExit exit = (*child)->Wait();
  EXPECT_TRUE(exit.signaled);
  EXPECT_EQ(exit.signal, SIGKILL);
}

TEST(ChildProcess, RunsAtTheAddedNiceness) {
  Collected base = RunToEnd(Shell("nice"));
  ChildSpec spec = Shell("nice");
  spec.nice = 7;
  Collected niced = RunToEnd(spec);
  ASSERT_EQ(base.out.size(), 1u);
  ASSERT_EQ(niced.out.size(), 1u);
  EXPECT_EQ(std::stoi(niced.out[0]), std::min(19, std::stoi(base.out[0]) + 7));
}

TEST(ChildProcess, MissingExecutableIsAnError) {
  ChildSpec spec;
  spec.argv = {"/nonexistent/citymesh-stage"};
  auto child = ChildProcess::Start(spec);
  ASSERT_FALSE(child.ok());
  EXPECT_THAT(std::string(child.status().message()), ::testing::HasSubstr("cannot run"));
}

TEST(ChildProcess, SignalsBlockedInTheParentAreUnblockedInTheChild) {
  sigset_t set, old;
  sigemptyset(&set);
  sigaddset(&set, SIGTERM);
  pthread_sigmask(SIG_BLOCK, &set, &old);
  Collected r = RunToEnd(Shell("kill -TERM $$; sleep 5; echo survived"));
  pthread_sigmask(SIG_SETMASK, &old, nullptr);
  EXPECT_TRUE(r.exit.signaled);
  EXPECT_EQ(r.exit.signal, SIGTERM);
}

}  // namespace
}  // namespace citymesh::service
