# citymesh — the commands of README.md. Every target installs what it needs first.
BUILD_DIR ?= build
JOBS ?= $(shell nproc)
CMAKE_FLAGS ?=
BIN := $(BUILD_DIR)/bin
# ccache hits across clones in other folders (CI builds a fresh clone): paths relative to the
# tree, and the working directory kept out of the hash although -g records it.
export CCACHE_BASEDIR := $(CURDIR)
export CCACHE_NOHASHDIR := 1

.PHONY: deps configure build test test-asan demo bench clean

deps:
	bash deploy/install-deps.sh

configure: deps
	cmake -S . -B $(BUILD_DIR) -G Ninja $(CMAKE_FLAGS)

build: configure
	cmake --build $(BUILD_DIR) -j $(JOBS)

# All unit, cross-process and end-to-end tests (ctest; names module/name), then test-asan.
test: build
	cd $(BUILD_DIR) && ctest --output-on-failure -j $(JOBS) --timeout 900
	$(MAKE) test-asan

# The main job on the embedded default: simulate the tiny block, reconstruct it with an embedded
# server and local workers, write the results to build/demo/result.
demo: build
	rm -rf $(BUILD_DIR)/demo
	$(BIN)/citymesh-simulate --preset tiny --seed 1 --out $(BUILD_DIR)/demo/block
	$(BIN)/citymesh run $(BUILD_DIR)/demo/block --out $(BUILD_DIR)/demo/result --workers 2
	@echo "demo: results in $(BUILD_DIR)/demo/result"

# Benchmarks print JSON lines; each compares against a baseline measured in the same run.
bench: build
	bash tests/bench/run.sh $(BUILD_DIR)

clean:
	rm -rf $(BUILD_DIR)

# Every C++ unit test (ctest label `unit`, cmake/CitymeshHelpers.cmake) and the fuzz corpus
# replays (tests/fuzz/), built with AddressSanitizer + UndefinedBehaviorSanitizer in their own tree
# (the tools they start, such as citymesh-server in server/binary, are instrumented too); any
# report (a leak included) fails; tests/lsan.supp lists the leaks of Debian libraries, each with
# its reason. Not the Python/Node integration and end-to-end tests: they run whole pipelines,
# minutes already, several times that under ASan.
ASAN_BUILD_DIR ?= build-asan

test-asan: deps
	cmake -S . -B $(ASAN_BUILD_DIR) -G Ninja -DCITYMESH_SANITIZE=ON $(CMAKE_FLAGS)
	cmake --build $(ASAN_BUILD_DIR) -j $(JOBS)
	cd $(ASAN_BUILD_DIR) && ASAN_OPTIONS=detect_leaks=1:abort_on_error=1 \
	  LSAN_OPTIONS=suppressions=$(CURDIR)/tests/lsan.supp:print_suppressions=0 \
	  UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 \
	  ctest --output-on-failure -j $(JOBS) --timeout 1800 --no-tests=error -L '^(unit|fuzz)$$'
