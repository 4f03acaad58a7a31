# Cross-process tests: real citymesh-server and citymesh-worker processes over 127.0.0.1 with a
# real SQLite file (harness.py). Python standard library only.
find_package(Python3 REQUIRED COMPONENTS Interpreter)

function(add_citymesh_integration_test name)
  add_test(NAME integration/${name}
           COMMAND ${Python3_EXECUTABLE} -m unittest -v test_${name}
           WORKING_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR})
  set_tests_properties(integration/${name} PROPERTIES TIMEOUT 600 LABELS integration
    ENVIRONMENT "CITYMESH_BIN_DIR=${CMAKE_RUNTIME_OUTPUT_DIRECTORY};CITYMESH_SOURCE_DIR=${PROJECT_SOURCE_DIR};PYTHONDONTWRITEBYTECODE=1")
endfunction()

add_citymesh_integration_test(upload_jobs)
add_citymesh_integration_test(crash)
add_citymesh_integration_test(bad_input)
add_citymesh_integration_test(stage_reuse)
add_citymesh_integration_test(shared_storage)
add_citymesh_integration_test(resource_faults)
add_citymesh_integration_test(isolation)
add_citymesh_integration_test(crash_random)
add_citymesh_integration_test(tls)

# Short load-and-soak (issue [I] item 5; `make bench` runs tests/bench/soak.py for 10 minutes):
# fails on any 5xx, file-descriptor growth or failed upload/job; latency and RSS are printed.
add_test(NAME integration/soak_short
         COMMAND ${Python3_EXECUTABLE} ${PROJECT_SOURCE_DIR}/tests/bench/soak.py --seconds 40
                 --pollers 100 --uploaders 2 --workers 2 --check
         WORKING_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR})
set_tests_properties(integration/soak_short PROPERTIES TIMEOUT 600 LABELS integration
  ENVIRONMENT "CITYMESH_BIN_DIR=${CMAKE_RUNTIME_OUTPUT_DIRECTORY};CITYMESH_SOURCE_DIR=${PROJECT_SOURCE_DIR};PYTHONDONTWRITEBYTECODE=1")
