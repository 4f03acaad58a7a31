# TESTING ONLY: the stage testing_sleep for scheduler and worker tests (--enable-test-stages).
add_citymesh_library(citymesh_worker_testing
  SOURCES testing_sleep.cc
  DEPS citymesh_worker_core absl::status absl::statusor absl::strings nlohmann_json::nlohmann_json)

add_citymesh_test(worker testing_sleep SOURCES testing_sleep_test.cc DEPS citymesh_worker_testing)
