# Browser tests of the web console (issue 9): Debian's headless Chromium driven by npm
# playwright-core (tools/), a real citymesh-server with local worker processes on port 0.
#   web/console      uploads the tiny block through the console, follows the job, opens the viewer;
#                    leaves its job for web/cesium_cors (fixture web_job)
#   web/cesium_cors  a bare CesiumJS page on another origin loads the job's tileset.json (CORS)
find_program(CITYMESH_NODE node)
if(CITYMESH_NODE AND TARGET citymesh_web)
  set(web_env
    "CITYMESH_BIN_DIR=${CMAKE_RUNTIME_OUTPUT_DIRECTORY};CITYMESH_SOURCE_DIR=${PROJECT_SOURCE_DIR};CITYMESH_E2E_DIR=${CMAKE_BINARY_DIR}/e2e;CITYMESH_WEB_TEST_DIR=${CMAKE_BINARY_DIR}/web-test")
  add_test(NAME web/console COMMAND ${CITYMESH_NODE} ${CMAKE_CURRENT_SOURCE_DIR}/console.test.mjs)
  set_tests_properties(web/console PROPERTIES TIMEOUT 900 LABELS web
    FIXTURES_REQUIRED tiny_block FIXTURES_SETUP web_job ENVIRONMENT "${web_env}")
  add_test(NAME web/cesium_cors COMMAND ${CITYMESH_NODE} ${CMAKE_CURRENT_SOURCE_DIR}/cesium_cors.test.mjs)
  set_tests_properties(web/cesium_cors PROPERTIES TIMEOUT 300 LABELS web
    FIXTURES_REQUIRED web_job ENVIRONMENT "${web_env}")
endif()
