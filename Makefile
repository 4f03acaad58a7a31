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

# The unit tests of the modules that take user data (manifests, HTTP requests, uploads and
# archives, the store and scheduler, PLY / COLMAP / feature files) and the fuzz corpus replays
# (tests/fuzz/), built with AddressSanitizer + UndefinedBehaviorSanitizer in their own tree; any
# report (a leak included) fails. Not the cross-process and end-to-end tests (integration/, e2e/,
# server/binary): they run the whole pipeline, minutes already, several times that under ASan.
# Not the image and geometry stages either (sfm matching, dense, mesh, texture): their inputs are
# our own stages' outputs, and building OpenCV/PCL/CGAL/Ceres-heavy code again with ASan would
# double CI's compile time (the COLMAP fuzz target compiles only the reader, without Ceres).
ASAN_BUILD_DIR ?= build-asan
ASAN_UNIT_TESTS := api/schemas api/block api/problem api/pipeline api/sha256 api/http_client \
  server/store server/message server/scheduler server/router server/uploads server/archive \
  server/maintenance schema/migrations cli/upload_plan worker/core dense/cloud sfm/model
ASAN_FUZZ_TARGETS := block http archive ply colmap
ASAN_TESTS := $(ASAN_UNIT_TESTS) $(addprefix fuzz/,$(ASAN_FUZZ_TARGETS))
_asan_empty :=
_asan_space := $(_asan_empty) $(_asan_empty)
ASAN_REGEX := ^($(subst $(_asan_space),|,$(strip $(ASAN_TESTS))))$$
ASAN_BINARIES := $(addsuffix _test,$(subst /,_,$(ASAN_UNIT_TESTS))) \
  $(addprefix fuzz_,$(ASAN_FUZZ_TARGETS))

test-asan: deps
	cmake -S . -B $(ASAN_BUILD_DIR) -G Ninja -DCITYMESH_SANITIZE=ON $(CMAKE_FLAGS)
	cmake --build $(ASAN_BUILD_DIR) -j $(JOBS) --target $(ASAN_BINARIES)
	cd $(ASAN_BUILD_DIR) && ASAN_OPTIONS=detect_leaks=1:abort_on_error=1 \
	  UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 \
	  ctest --output-on-failure -j $(JOBS) --timeout 900 --no-tests=error -R '$(ASAN_REGEX)'
