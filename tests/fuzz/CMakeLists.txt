# Fuzz targets for the code that takes hostile input first (issue 10 item 3, README
# "Development"). Each NAME_fuzzer.cc defines LLVMFuzzerTestOneInput and is built two ways:
#   normal build (g++): linked with replay_main.cc, a plain executable that runs every file of
#     corpus/NAME/ through the target once; ctest fuzz/NAME, so `make test` replays the corpus
#     (and `make test-asan` replays it under ASan + UBSan);
#   CITYMESH_FUZZ=ON (clang, build-fuzz/): linked with libFuzzer (-fsanitize=fuzzer), run for
#     minutes by tests/bench/bench_fuzz.sh from `make bench`.
# Corpora are small files in corpus/NAME/ (made from api/testdata, the simulator, a tiny COLMAP
# model), dictionaries in dict/NAME.dict.
set(_fuzz_dir ${CMAKE_CURRENT_SOURCE_DIR})

function(add_citymesh_fuzzer name)
  cmake_parse_arguments(ARG "" "" "SOURCES;DEPS" ${ARGN})
  set(exe fuzz_${name})
  if(CITYMESH_FUZZ)
    add_executable(${exe} ${name}_fuzzer.cc ${ARG_SOURCES})
    target_link_options(${exe} PRIVATE -fsanitize=fuzzer)
  else()
    add_executable(${exe} ${name}_fuzzer.cc replay_main.cc ${ARG_SOURCES})
  endif()
  citymesh_target_defaults(${exe})
  target_link_libraries(${exe} PRIVATE ${ARG_DEPS})
  add_test(NAME fuzz/${name} COMMAND ${exe} ${_fuzz_dir}/corpus/${name})
  set_tests_properties(fuzz/${name} PROPERTIES TIMEOUT 120 LABELS "fuzz"
    ENVIRONMENT "CITYMESH_BIN_DIR=${CMAKE_RUNTIME_OUTPUT_DIRECTORY};CITYMESH_SOURCE_DIR=${PROJECT_SOURCE_DIR}")
endfunction()

if(TARGET citymesh_api)
  add_citymesh_fuzzer(block DEPS citymesh_api nlohmann_json::nlohmann_json)
endif()
if(TARGET citymesh_server_app)
  add_citymesh_fuzzer(http DEPS citymesh_server_app nlohmann_json::nlohmann_json)
  add_citymesh_fuzzer(archive DEPS citymesh_server_app)
endif()
if(TARGET citymesh_dense_cloud)
  # reference_cloud.cc is compiled in rather than linking citymesh_evaluate_report, which would
  # bring OpenCV and CGAL (and minutes of instrumented compiling) for one 100-line reader that
  # only needs ply.h.
  add_citymesh_fuzzer(ply SOURCES ${PROJECT_SOURCE_DIR}/worker/evaluate/reference_cloud.cc
    DEPS citymesh_dense_cloud)
endif()
if(TARGET citymesh_sfm_model)
  # The reader and the model it fills are compiled in rather than linking citymesh_sfm_adjust,
  # whose bundle adjustment brings Ceres: the instrumented trees (build-fuzz/, build-asan/) then
  # build two small files instead of every Ceres-templated one.
  add_citymesh_fuzzer(colmap
    SOURCES ${PROJECT_SOURCE_DIR}/worker/sfm/adjust/colmap_model.cc
            ${PROJECT_SOURCE_DIR}/worker/sfm/adjust/reconstruction.cc
    DEPS citymesh_sfm_model)
endif()
