# citymesh — the commands of README.md. Every target installs what it needs first.
BUILD_DIR ?= build
JOBS ?= $(shell nproc)
CMAKE_FLAGS ?=
BIN := $(BUILD_DIR)/bin
# ccache hits across clones in other folders (CI builds a fresh clone): paths relative to the
# tree, and the working directory kept out of the hash although -g records it.
export CCACHE_BASEDIR := $(CURDIR)
export CCACHE_NOHASHDIR := 1

.PHONY: deps configure build test demo bench clean

deps:
	bash deploy/install-deps.sh

configure: deps
	cmake -S . -B $(BUILD_DIR) -G Ninja $(CMAKE_FLAGS)

build: configure
	cmake --build $(BUILD_DIR) -j $(JOBS)

# All unit, cross-process and end-to-end tests (ctest; names module/name).
test: build
	cd $(BUILD_DIR) && ctest --output-on-failure -j $(JOBS) --timeout 900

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
