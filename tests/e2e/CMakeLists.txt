# End-to-end pipeline tests: the simulator's `tiny` block (seed 7) through `citymesh run` (an
# embedded server, real worker processes, SQLite), scored against the simulator's truth.
# The block is generated once per build tree by the fixture test e2e/simulate_tiny.
find_package(Python3 REQUIRED COMPONENTS Interpreter)

set(CITYMESH_E2E_DIR ${CMAKE_BINARY_DIR}/e2e)
set(e2e_env
  "CITYMESH_BIN_DIR=${CMAKE_RUNTIME_OUTPUT_DIRECTORY};CITYMESH_SOURCE_DIR=${PROJECT_SOURCE_DIR};CITYMESH_E2E_DIR=${CITYMESH_E2E_DIR};PYTHONDONTWRITEBYTECODE=1")

add_test(NAME e2e/simulate_tiny
         COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/simulate_tiny.py)
set_tests_properties(e2e/simulate_tiny PROPERTIES TIMEOUT 600 LABELS e2e
  FIXTURES_SETUP tiny_block ENVIRONMENT "${e2e_env}")

function(add_citymesh_e2e_test name)
  add_test(NAME e2e/${name}
           COMMAND ${Python3_EXECUTABLE} -m unittest -v test_${name}
           WORKING_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR})
  set_tests_properties(e2e/${name} PROPERTIES TIMEOUT 1200 LABELS e2e
    FIXTURES_REQUIRED tiny_block ENVIRONMENT "${e2e_env}")
endfunction()

add_citymesh_e2e_test(pipeline_tiny)
