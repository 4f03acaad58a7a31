# citymesh-server (DESIGN.md §5). Libraries:
#   citymesh_server_store  SQLite store + blob store (files under DATA_DIR)
#   citymesh_server_http   plain Request/Response, and the Beast listener (the only Beast code)
#   citymesh_server_app    auth, datasets + uploads + archives, scheduler, router/handlers
add_citymesh_library(citymesh_server_store
  SOURCES store/db.cc store/blob.cc
  DEPS citymesh_api citymesh_schema absl::status absl::statusor absl::strings SQLite::SQLite3 OpenSSL::Crypto)

if(TARGET citymesh_api)
  add_citymesh_library(citymesh_server_http
    SOURCES http/message.cc http/listener.cc
    DEPS citymesh_api absl::status absl::strings nlohmann_json::nlohmann_json Boost::headers
         Threads::Threads)

  add_citymesh_test(server store SOURCES store/store_test.cc DEPS citymesh_server_store)
  add_citymesh_test(server message SOURCES http/message_test.cc DEPS citymesh_server_http)
endif()

if(TARGET citymesh_api)
  include(${CMAKE_CURRENT_SOURCE_DIR}/app/CMakeLists.txt)
endif()

if(TARGET citymesh_server_app)
  add_citymesh_executable(citymesh-server
    SOURCES main.cc
    DEPS citymesh_server_app CLI11::CLI11 spdlog::spdlog Threads::Threads)
endif()
if(TARGET citymesh-server)
  add_citymesh_test(server binary SOURCES binary_test.cc DEPS citymesh_server_store
                    nlohmann_json::nlohmann_json TIMEOUT 60)
  add_dependencies(server_binary_test citymesh-server)
endif()

# The web console (server/web/, issue 9): bundled by esbuild from the npm packages pinned in
# server/web/package-lock.json (deploy/install-deps.sh runs `npm ci` there) into
# ${CMAKE_BINARY_DIR}/web, where citymesh-server finds it (bin/../web; server/app/web.h).
find_program(CITYMESH_NODE node)
if(CITYMESH_NODE AND EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/web/node_modules/esbuild/package.json)
  file(GLOB citymesh_web_sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/web/src/*)
  add_custom_command(
    OUTPUT ${CMAKE_BINARY_DIR}/web/index.html ${CMAKE_BINARY_DIR}/web/app.js
    COMMAND ${CITYMESH_NODE} ${CMAKE_CURRENT_SOURCE_DIR}/web/build.mjs --out ${CMAKE_BINARY_DIR}/web
    DEPENDS ${citymesh_web_sources} ${CMAKE_CURRENT_SOURCE_DIR}/web/build.mjs
            ${CMAKE_CURRENT_SOURCE_DIR}/web/package-lock.json ${PROJECT_SOURCE_DIR}/api/openapi.yaml
    WORKING_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR}/web
    COMMENT "Bundling the web console (server/web) into ${CMAKE_BINARY_DIR}/web"
    VERBATIM)
  add_custom_target(citymesh_web ALL DEPENDS ${CMAKE_BINARY_DIR}/web/index.html)
  # The console's pure functions (camera centres from images.txt, folder paths): node --test.
  add_test(NAME web/units COMMAND ${CITYMESH_NODE} --test ${CMAKE_CURRENT_SOURCE_DIR}/web/src/units.test.mjs)
  set_tests_properties(web/units PROPERTIES TIMEOUT 60 LABELS web)
  if(TARGET citymesh-server)
    add_dependencies(citymesh-server citymesh_web)
  endif()
else()
  message(STATUS "web console not bundled: needs node and server/web/node_modules "
                 "(deploy/install-deps.sh); citymesh-server answers / with the JSON landing page")
endif()
