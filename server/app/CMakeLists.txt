# Included from server/CMakeLists.txt (needs citymesh_api).
add_citymesh_library(citymesh_server_app
  SOURCES app/common.cc app/auth.cc app/archive.cc app/datasets.cc app/upload_pipeline.cc app/scheduler.cc
          app/router.cc app/comparisons.cc app/maintenance.cc app/web.cc app/dispatch.cc
  DEPS citymesh_server_http citymesh_server_store citymesh_api LibArchive::LibArchive
       nlohmann_json::nlohmann_json absl::status absl::statusor absl::strings)

add_citymesh_test(server scheduler SOURCES app/scheduler_test.cc DEPS citymesh_server_app)
add_citymesh_test(server router SOURCES app/router_test.cc DEPS citymesh_server_app)
add_citymesh_test(server comparisons SOURCES app/comparisons_test.cc DEPS citymesh_server_app)
add_citymesh_test(server upload_pipeline SOURCES app/upload_pipeline_test.cc DEPS citymesh_server_app)
add_citymesh_test(server uploads SOURCES app/uploads_test.cc DEPS citymesh_server_app)
add_citymesh_test(server archive SOURCES app/archive_test.cc DEPS citymesh_server_app)
add_citymesh_test(server maintenance SOURCES app/maintenance_test.cc DEPS citymesh_server_app)
add_citymesh_test(server dispatch SOURCES app/dispatch_test.cc DEPS citymesh_server_app)
add_citymesh_test(server web SOURCES app/web_test.cc DEPS citymesh_server_app)
