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
